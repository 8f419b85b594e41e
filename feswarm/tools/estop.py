"""``feswarm estop --scenario S [--kill] [--uav ID]``: emergency stop. Every plant and bridge
of the swarm (several bridges flying one swarm: each, its own vehicles) lands every vehicle;
with ``--kill`` (or a bridge started with ``--kill``) a bridge cuts the motors instead. With
``--uav ID`` only that vehicle stops, and the rest fly on (a one-vehicle command,
feswarm.tools.command: answered by the host that flies it)."""

from __future__ import annotations

import argparse
import time

import zenoh

from feswarm.kernel import qos, wire
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.inbox import Latest
from feswarm.kernel.procargs import add_scenario_arguments, scenario_from_args, setup_logging
from feswarm.kernel.session import add_zenoh_arguments
from feswarm.tools.command import send
from feswarm.tools.reach import live_scenario, open_tool


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p, of_live_run=True)
    p.add_argument("--id", default="operator", help="who stops (default: operator)")
    p.add_argument("--kill", action="store_true",
                   help="cut the motors instead of landing (bridges; the simulator lands)")
    p.add_argument("--uav", metavar="ID",
                   help="stop this vehicle only; the rest fly on (realtime runs)")
    p.add_argument("--wait", type=float, default=10.0,
                   help="with --uav: seconds to follow the vehicle until it has stopped "
                        "(default 10)")
    add_zenoh_arguments(p)


#: How long the stop waits to hear the vehicles' safety layers act on it.
ACK_TIMEOUT_S = 2.0


def main(args: argparse.Namespace) -> int:
    """Exit 0 once a plant or bridge reported a vehicle landing because of this stop; 1 if
    none did within ACK_TIMEOUT_S (no plant or bridge, every vehicle already down, or the
    router's access control dropped the stop), so an operator is never told "stopped"
    on faith. With ``--uav``: as ``feswarm land`` (feswarm.tools.command.send; 5: two
    different answers, none believed)."""
    log = setup_logging("estop")
    if args.uav is not None:
        return send(args, args.uav, "kill" if args.kill else "estop", log)
    args = live_scenario(args)
    sc = scenario_from_args(args)
    acted: Latest[str] = Latest()  # uav -> the host whose safety layer reported it

    def on_uav_status(sample: zenoh.Sample) -> None:
        st = wire.decode(wire.UavStatus, sample.payload.to_bytes(), str(sample.key_expr),
                         wire.Rejects(log))
        if st is not None and st.cause in (wire.Cause.ESTOP, wire.Cause.ESTOP_KILL):
            acted.put(wire.uav_of(str(sample.key_expr)), st.sender)

    with open_tool(args, "operator", swarm=sc.name) as session:
        carriers = {wire.token_of(str(r.ok.key_expr))[0]
                    for role in wire.POSE_PUBLISHERS
                    for r in session.liveliness().get(wire.key_alive(sc.name, role),
                                                      timeout=ACK_TIMEOUT_S) if r.ok}
        sub = session.declare_subscriber(wire.key_uav_status(sc.name), on_uav_status)
        stop = wire.encode(wire.EStop(sender=args.id, seq=int(time.time() * 1e3), t=0.0,
                                      kill=args.kill))
        session.put(wire.key_estop(sc.name), stop, **qos.ESTOP)
        log.warning("emergency stop%s sent to swarm %s (plants and bridges alive: %s)",
                    " (kill)" if args.kill else "", sc.name, ", ".join(sorted(carriers))
                    or "none seen")
        # Sent again until every vehicle has reported, or the deadline (one already on the
        # ground reports nothing): it is sent without blocking (feswarm.kernel.qos), so
        # that a slow subscriber cannot hold it up, and may be lost on a congested link.
        deadline = time.monotonic() + ACK_TIMEOUT_S
        while not acted.wait_for(lambda a: len(a) >= len(sc.ids),
                                 min(qos.SAY_AGAIN_S, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline:
                break
            session.put(wire.key_estop(sc.name), stop, **qos.ESTOP)
        sub.undeclare()
    landing = acted.snapshot()
    if not landing:
        log.error("no vehicle of swarm %s reported landing on the stop within %.0f s: no "
                  "plant or bridge running, every vehicle already down, or the router's "
                  "access control dropped it (are these this swarm's credentials?)",
                  sc.name, ACK_TIMEOUT_S)
        return ExitStatus.ERROR
    by_host: dict[str, list[str]] = {}
    for uav, host in sorted(landing.items()):
        by_host.setdefault(host, []).append(uav)
    log.warning("acknowledged: %d vehicle(s) %s (%s)", len(landing), ", ".join(sorted(landing)),
                "; ".join(f"{h}: {', '.join(u)}" for h, u in sorted(by_host.items())))
    return ExitStatus.SUCCESS
