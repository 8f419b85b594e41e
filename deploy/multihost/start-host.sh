#!/usr/bin/env bash
# Start this machine's share of a feswarm run: the router, the plant (or the bridge), the
# monitor, the density driver, or some agents. Every process is the project's CLI with its
# own credentials from KEYS, a folder written once by
#   feswarm keys --scenario formation --out KEYS --tls --router 10.0.0.1
# and copied to every machine (each needs only its processes' files): over TLS when
# KEYS/tls/ca.pem exists, else tcp with user/password. OPEN=1 instead runs everything on
# an open router (anyone on the network can then send anything under any name).
# See deploy/multihost/README.md for the walk-through.
#
#   KEYS=/etc/feswarm/keys ROUTER_HOST=10.0.0.1 deploy/multihost/start-host.sh router
#   KEYS=/etc/feswarm/keys ROUTER_HOST=10.0.0.1 deploy/multihost/start-host.sh plant
#   KEYS=/etc/feswarm/keys ROUTER_HOST=10.0.0.1 deploy/multihost/start-host.sh agents m1 m2 f1
#   KEYS=/etc/feswarm/keys ROUTER_HOST=10.0.0.1 deploy/multihost/start-host.sh monitor
#
# Environment: ROUTER_HOST (required), KEYS or OPEN=1 (one of them required), SCENARIO
# (default formation), FESWARM (the feswarm
# command, default `feswarm`), FESWARM_ARGS (scenario overrides for every process but the
# router, alike on every machine, e.g. "--duration 10"), ZENOH_ARGS (for every process, the
# router included, e.g. "--lease-ms 10000" on lossy links), OUT (the monitor's results,
# default results/multihost), LOGS (default logs/multihost). The script waits for the processes it started and exits with the first
# failure's code.
set -euo pipefail
role=${1:?usage: start-host.sh router|plant|bridge|monitor|density|agents ID...}
shift
: "${ROUTER_HOST:?set ROUTER_HOST to the address of the router host}"
here=$(cd "$(dirname "$0")" && pwd)
scenario=${SCENARIO:-formation}
# The project's venv when there is one (make installs feswarm only there), else PATH.
if [ -z "${FESWARM:-}" ] && [ -x "$here/../../.venv/bin/feswarm" ]; then
  FESWARM="$here/../../.venv/bin/feswarm"
fi
feswarm=${FESWARM:-feswarm}
logs=${LOGS:-logs/multihost}
read -r -a extra <<< "${FESWARM_ARGS:-}"
read -r -a zargs <<< "${ZENOH_ARGS:-}"
mkdir -p "$logs"
trap 'kill $(jobs -p) 2>/dev/null || true' EXIT
pids=()

start() {  # start NAME ARGS...: one process in the background, its log in $logs/NAME.log
  local name=$1; shift
  "$@" >"$logs/$name.log" 2>&1 &
  pids+=($!)
  echo "started $name (pid $!), log $logs/$name.log"
}

if [ -n "${KEYS:-}" ]; then
  [ -f "$KEYS/router.json5" ] || [ -d "$KEYS/clients" ] \
    || { echo "KEYS=$KEYS holds no feswarm keys output" >&2; exit 2; }
  scheme=tcp
  [ -f "$KEYS/tls/ca.pem" ] && scheme=tls
  creds() { echo --zenoh-config "$KEYS/clients/$1.json5"; }
elif [ "${OPEN:-}" = 1 ]; then
  scheme=tcp
  creds() { :; }
else
  echo "set KEYS to a folder of \`feswarm keys\` (or OPEN=1 for an open router)" >&2
  exit 2
fi
endpoint="$scheme/$ROUTER_HOST:7447"

if [ "$role" = router ]; then
  if [ -n "${KEYS:-}" ]; then auth=(--zenoh-config "$KEYS/router.json5"); else auth=(--open); fi
  start router $feswarm router "${auth[@]}" --listen "$endpoint" "${zargs[@]}"
else
  common=(--scenario "$scenario" --connect "$endpoint" "${zargs[@]}" "${extra[@]}")
  # shellcheck disable=SC2046  # creds prints two words, or none
  case $role in
    plant)   start plant $feswarm plant "${common[@]}" $(creds plant) ;;
    bridge)  start bridge $feswarm bridge "${common[@]}" $(creds bridge) "$@" ;;
    monitor) start monitor $feswarm monitor "${common[@]}" $(creds monitor) \
               --out "${OUT:-results/multihost}" ;;
    density) start density $feswarm density "${common[@]}" $(creds density) ;;
    agents)
      [ $# -gt 0 ] || { echo "agents: name the UAV ids this machine runs" >&2; exit 2; }
      for id in "$@"; do
        start "agent-$id" $feswarm agent "${common[@]}" $(creds "$id") --id "$id"
      done ;;
    *) echo "unknown role '$role'" >&2; exit 2 ;;
  esac
fi
status=0
for pid in "${pids[@]}"; do
  wait "$pid" || { rc=$?; [ $status -ne 0 ] || status=$rc; }
done
exit $status
