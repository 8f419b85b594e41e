#!/usr/bin/env bash
# TCP settings for hosts whose links to the router lose packets (radio, a busy Wi-Fi).
# Run as root on every such host, the router's included, before starting the processes:
#
#   sudo deploy/multihost/tune-lossy-link.sh
#
# Why: Zenoh's links are TCP, and TCP retransmits a lost segment only after its
# retransmission timeout, at least 200 ms by default and doubled on every loss in a row. At
# 20 % loss that silences a live link for seconds now and then: vehicles hold, and the
# formation ended 0.7 m off in a 20 s run. With a 20 ms floor, linear timeouts for thin
# streams and a 1 s ceiling, the same run ends within 0.1 mm (tests/test_multihost.py).
# The floor does most of it. It suits links whose round trip is below ~20 ms plus jitter;
# a shorter floor only costs a spurious retransmission now and then, which Linux detects.
#
# The settings are per network namespace and are lost on reboot (persist them in
# /etc/sysctl.d/ if wanted). tcp_rto_min_us needs Linux >= 6.11 and tcp_rto_max_ms
# Linux >= 6.15; on older kernels set the floor per route instead:
#   ip route change <subnet of the router> dev <if> rto_min 20ms
set -euo pipefail
for kv in net.ipv4.tcp_rto_min_us=20000 net.ipv4.tcp_thin_linear_timeouts=1 \
          net.ipv4.tcp_rto_max_ms=1000; do
  key=${kv%%=*}
  if [ -e "/proc/sys/${key//.//}" ]; then
    sysctl -q -w "$kv"
    echo "set $kv"
  else
    echo "warning: this kernel has no $key; see the header of $0" >&2
  fi
done
