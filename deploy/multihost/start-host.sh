#!/usr/bin/env bash
# Start this machine's share of a feswarm run: the router, the plant (or the bridge), the
# monitor, the density driver, or some agents. Every process is the project's CLI with a
# Zenoh config file that names the router's endpoint (deploy/zenoh/*.json5, ROUTER_HOST
# filled in). See deploy/multihost/README.md for the walk-through.
#
#   ROUTER_HOST=10.0.0.1 deploy/multihost/start-host.sh router
#   ROUTER_HOST=10.0.0.1 deploy/multihost/start-host.sh plant
#   ROUTER_HOST=10.0.0.1 deploy/multihost/start-host.sh agents m1 m2 f1
#   ROUTER_HOST=10.0.0.1 deploy/multihost/start-host.sh monitor
#
# Environment: ROUTER_HOST (required), SCENARIO (default formation), FESWARM (the feswarm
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
zenoh_dir="$here/../zenoh"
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
conf=$(mktemp --suffix=.json5)
trap 'rm -f "$conf"; kill $(jobs -p) 2>/dev/null || true' EXIT
pids=()

start() {  # start NAME ARGS...: one process in the background, its log in $logs/NAME.log
  local name=$1; shift
  "$@" >"$logs/$name.log" 2>&1 &
  pids+=($!)
  echo "started $name (pid $!), log $logs/$name.log"
}

if [ "$role" = router ]; then
  start router $feswarm router --zenoh-config "$zenoh_dir/router.json5" \
    --listen "tcp/$ROUTER_HOST:7447" "${zargs[@]}"
else
  sed "s/ROUTER_HOST/$ROUTER_HOST/" "$zenoh_dir/client.json5" > "$conf"
  common=(--scenario "$scenario" --zenoh-config "$conf" "${zargs[@]}" "${extra[@]}")
  case $role in
    plant)   start plant $feswarm plant "${common[@]}" ;;
    bridge)  start bridge $feswarm bridge "${common[@]}" "$@" ;;
    monitor) start monitor $feswarm monitor "${common[@]}" --out "${OUT:-results/multihost}" ;;
    density) start density $feswarm density "${common[@]}" ;;
    agents)
      [ $# -gt 0 ] || { echo "agents: name the UAV ids this machine runs" >&2; exit 2; }
      for id in "$@"; do start "agent-$id" $feswarm agent "${common[@]}" --id "$id"; done ;;
    *) echo "unknown role '$role'" >&2; exit 2 ;;
  esac
fi
status=0
for pid in "${pids[@]}"; do
  wait "$pid" || { rc=$?; [ $status -ne 0 ] || status=$rc; }
done
exit $status
