"""The messaging floor of a lockstep tick: what N agent processes cost that do nothing but
answer.

A minimal host publishes N poses per tick (one ``wire.Pose`` per vehicle, on the pose keys,
with the plant's QoS) and waits for N answers; each minimal agent, a separate OS process,
receives its own pose on a FIFO channel, decodes it with msgspec, encodes a
``wire.Setpoint`` for the same tick and puts it. Every process is a client of one router in
the calling process, as under ``feswarm run``. No physics, no planning, no safety layer: the
cost of a feswarm tick above this is the runtime's own.

    .venv/bin/python bench/scale_floor.py --n 5 --ticks 1000     # prints the measurement

``measure_floor`` is what bench/bench_scale.py calls; ``agent`` and ``host`` are the child
processes' entry points (``scale_floor.py agent ...``).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import numpy  # noqa: F401  (the floor's process holds what every feswarm process does)
import zenoh

from feswarm.kernel import wire
from feswarm.kernel.procargs import peak_rss_kb
from feswarm.kernel.session import ZenohOptions, client_config, router_config

SWARM = "floor"
WARMUP_TICKS = 20
TAU_S = 0.005
#: The plant's pose QoS (plant/process.py): a lockstep tick must never lose one.
QOS = dict(congestion_control=zenoh.CongestionControl.BLOCK,
           priority=zenoh.Priority.DATA_HIGH, express=False)


def cpu_ms() -> float:
    """CPU time of this process so far, every thread (as feswarm's ``cpu_ms``) [ms]."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return (ru.ru_utime + ru.ru_stime) * 1e3


def agent_ids(n: int) -> list[str]:
    return [f"a{i:02d}" for i in range(1, n + 1)]


def agent(endpoint: str, me: str, ticks: int, out: Path) -> None:
    """Answer every pose of ``me`` until the last tick; write the loop's CPU per step."""
    decoder = msgspec.msgpack.Decoder(wire.Pose)
    with zenoh.open(client_config(ZenohOptions(endpoints=(endpoint,)))) as session:
        sub = session.declare_subscriber(wire.key_pose(SWARM, me),
                                         zenoh.handlers.RingChannel(1024))
        pub = session.declare_publisher(wire.key_setpoint(SWARM, me), **QOS)
        token = session.liveliness().declare_token(wire.key_token(SWARM, "agent", me, session))
        steps, cpu0 = 0, None
        while True:
            sample = sub.recv()
            if cpu0 is None:
                cpu0 = cpu_ms()
            pose = decoder.decode(sample.payload.to_bytes())
            pub.put(wire.encode(wire.Setpoint(sender=me, seq=pose.seq, t=pose.t,
                                              tick=pose.tick, pos=pose.pos)))
            steps += 1
            if pose.tick >= ticks - 1:
                break
        loop_cpu = cpu_ms() - cpu0
        token.undeclare()
    out.write_text(json.dumps({"steps": steps, "loop_cpu_ms": loop_cpu,
                               "process_cpu_ms": cpu_ms(),
                               "rss_peak_kb": peak_rss_kb()}))


def host(endpoint: str, n: int, ticks: int, out: Path, startup_timeout_s: float) -> None:
    """Publish N poses per tick, wait for N answers to it; write wall and CPU per tick of the
    ticks after the warm-up."""
    ids = agent_ids(n)
    decoder = msgspec.msgpack.Decoder(wire.Setpoint)
    with zenoh.open(client_config(ZenohOptions(endpoints=(endpoint,)))) as session:
        pubs = [session.declare_publisher(wire.key_pose(SWARM, i), **QOS) for i in ids]
        answers = session.declare_subscriber(wire.key_setpoint(SWARM),
                                             zenoh.handlers.FifoChannel(4 * n + 64))
        deadline = time.monotonic() + startup_timeout_s
        while len(list(session.liveliness().get(wire.key_alive(SWARM, "agent"),
                                                 timeout=2.0))) < n:
            if time.monotonic() > deadline:
                raise SystemExit(f"floor host: not all {n} agents up in {startup_timeout_s} s")
            time.sleep(0.1)  # polling a condition, with a deadline
        wall0 = cpu0 = 0.0
        for k in range(ticks):
            if k == WARMUP_TICKS:
                wall0, cpu0 = time.perf_counter(), cpu_ms()
            t = k * TAU_S
            for j, (_uav, pub) in enumerate(zip(ids, pubs)):
                pub.put(wire.encode(wire.Pose(sender="host", seq=k, t=t, tick=k,
                                              pos=(float(j), 0.0, 1.0))))
            got = 0
            while got < n:
                if decoder.decode(answers.recv().payload.to_bytes()).tick == k:
                    got += 1
        timed = ticks - WARMUP_TICKS
        wall, cpu = time.perf_counter() - wall0, cpu_ms() - cpu0
    out.write_text(json.dumps({"ticks": timed, "ms_per_tick": wall * 1e3 / timed,
                               "host_cpu_ms_per_tick": cpu / timed}))


def measure_floor(n: int, ticks: int, workdir: Path, startup_timeout_s: float = 600.0
                  ) -> dict[str, float]:
    """The floor at N agents: ms per tick and host CPU per tick (after a warm-up), the
    median agent's loop CPU per step [ms] and its peak resident memory [MB]."""
    # Here, not at the top: the floor's agents must not hold feswarm run's modules.
    from feswarm.tools.run import free_local_endpoint

    workdir.mkdir(parents=True, exist_ok=True)
    endpoint = free_local_endpoint()
    me = [sys.executable, str(Path(__file__).resolve())]
    procs: list[subprocess.Popen] = []
    with zenoh.open(router_config(ZenohOptions(endpoints=(endpoint,)))):
        try:
            for i in agent_ids(n):
                procs.append(subprocess.Popen(
                    [*me, "agent", "--connect", endpoint, "--id", i, "--ticks", str(ticks),
                     "--out", str(workdir / f"{i}.json")], stdin=subprocess.DEVNULL))
            hostp = subprocess.Popen(
                [*me, "host", "--connect", endpoint, "--n", str(n), "--ticks", str(ticks),
                 "--out", str(workdir / "host.json"), "--startup-timeout",
                 str(startup_timeout_s)], stdin=subprocess.DEVNULL)
            procs.append(hostp)
            for p in procs:
                if p.wait(timeout=startup_timeout_s + ticks) != 0:
                    raise RuntimeError(f"floor at N = {n}: {p.args[2]} exited {p.returncode}")
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
    h = json.loads((workdir / "host.json").read_text())
    agents = [json.loads((workdir / f"{i}.json").read_text()) for i in agent_ids(n)]
    return {"ms_per_tick": h["ms_per_tick"], "host_cpu_ms_per_tick": h["host_cpu_ms_per_tick"],
            "agent_cpu_ms_per_step": statistics.median(a["loop_cpu_ms"] / a["steps"]
                                                       for a in agents),
            "agent_rss_mb": statistics.median(a["rss_peak_kb"] for a in agents) / 1024}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="role")
    a = sub.add_parser("agent")
    a.add_argument("--connect", required=True)
    a.add_argument("--id", required=True)
    a.add_argument("--ticks", type=int, required=True)
    a.add_argument("--out", type=Path, required=True)
    h = sub.add_parser("host")
    h.add_argument("--connect", required=True)
    h.add_argument("--n", type=int, required=True)
    h.add_argument("--ticks", type=int, required=True)
    h.add_argument("--out", type=Path, required=True)
    h.add_argument("--startup-timeout", type=float, default=600.0)
    ap.add_argument("--n", type=int, default=5, help="without a role: measure at N agents")
    ap.add_argument("--ticks", type=int, default=1000)
    args = ap.parse_args()
    if args.role == "agent":
        agent(args.connect, args.id, args.ticks, args.out)
    elif args.role == "host":
        host(args.connect, args.n, args.ticks, args.out, args.startup_timeout)
    else:
        import tempfile
        with tempfile.TemporaryDirectory() as tmp:
            print(json.dumps(measure_floor(args.n, args.ticks, Path(tmp))))


if __name__ == "__main__":
    main()
