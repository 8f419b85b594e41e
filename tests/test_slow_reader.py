"""A slow reader cannot stall the swarm (issue 12, row 9): a subscriber on the swarm's
``**`` that reads one message per second, in realtime and in lockstep, with and without
access control. Poses and setpoints used to block for room in every subscriber's queue, so
one such reader stalled the router: after ~11 s every vehicle of a realtime run held, then
landed. Now every message is sent without blocking (feswarm.kernel.qos): the reader's own
queue drops, and the run is the unattacked one."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from feswarm.kernel import wire
from tests.conftest import finish, wait_for_port
from tests.test_security import REL, creds

pytestmark = pytest.mark.multiprocess

RUN_TIMEOUT_S = 300
SWARM = "formation"
#: The run's length [s]: the reader's queue in the router (and the sockets' buffers) took
#: 11-16 s of a realtime formation run to fill, before any vehicle held.
DURATION = 30
TICKS = DURATION * 200 + 1


def start_slow_reader(swarm, *config: str) -> subprocess.Popen:
    """The reader, subscribed before any other process of the run starts."""
    reader = swarm.command("slow", [sys.executable, "-m", "tests.slow_reader",
                                    f"fes/v1/{SWARM}/**", "--connect", swarm.endpoint,
                                    *config])
    log = swarm.workdir / "slow.log"
    wait_until_logged(swarm, log, "subscribed", reader)
    return reader


def wait_until_logged(swarm, path, text: str, proc: subprocess.Popen, timeout: float = 60
                      ) -> None:
    deadline = time.monotonic() + timeout
    while text not in path.read_text(errors="replace"):
        assert proc.poll() is None and time.monotonic() < deadline, swarm.logs()
        time.sleep(0.05)  # polling a condition, with a deadline


# The realtime runs fly on the wall clock and assert their rates: alone (pyproject's
# markers); the lockstep ones run beside the rest.
@pytest.mark.parametrize("clock", ["lockstep",
                                   pytest.param("realtime", marks=pytest.mark.alone)])
@pytest.mark.parametrize("acl", [False, True], ids=["open", "acl"])
def test_a_subscriber_reading_one_message_per_second_changes_nothing(swarm, tmp_path, clock,
                                                                     acl):
    out = tmp_path / "out"
    common = ["--scenario", SWARM, "--duration", str(DURATION), "--clock", clock]
    if acl:  # the operator's credentials: allowed to read everything
        swarm.spawn("router", "router", "--listen", swarm.endpoint,
                    "--zenoh-config", f"{REL}/router.json5", connect=False)
    else:
        swarm.spawn("router", "router", "--listen", swarm.endpoint, connect=False)
    wait_for_port(swarm.port, 30)
    reader = start_slow_reader(swarm, *(creds("operator") if acl else ()))

    def who(name: str) -> list[str]:
        return creds(name) if acl else []

    swarm.spawn("monitor", "monitor", *common, "--out", str(out), *who("monitor"))
    for v in ("m1", "m2", "f1", "f2", "f3"):
        swarm.spawn(f"agent-{v}", "agent", *common, "--id", v, *who(v))
    swarm.spawn("plant", "plant", *common, *who("plant"))
    s = finish(swarm, out, timeout=RUN_TIMEOUT_S, skip=("slow",))
    assert reader.poll() is None, swarm.logs()  # it read on, slowly, to the end
    read = int((swarm.workdir / "slow.log").read_text().split()[-1])
    assert read < 600, read  # one per second of the run's wall time
    plant = s.processes["plant/plant"]
    print(f"{clock}, {'acl' if acl else 'open'}: the reader read {read} messages; final error "
          f"{s.formation.final_error_m * 1e3:.3f} mm, {s.samples} samples, "
          f"{plant.host.ticks_sent_again} ticks sent again")
    # A realtime run lands at its end; its agents' first answers (their warm-up) may come
    # after the setpoint lease's 0.25 s, and the vehicles then hold until they do.
    routine = {wire.Cause.END_OF_RUN, wire.Cause.TOUCHDOWN}
    start_up = {wire.Cause.LEASE_HOLD, wire.Cause.RESUMED}
    assert not [e for e in s.safety_events if e.cause not in routine
                and not (e.cause in start_up and e.t_s < 1.0)], s.safety_events
    assert plant.host.step_timeouts == 0
    # A lockstep plant held up in a put for longer than an agent's step timeout would show
    # here: the agents' waits for their neighbours' poses timing out.
    for name, proc in s.processes.items():
        if name.startswith("agent/"):
            assert proc.agent.waits_timed_out == 0, (name, proc)
    if clock == "lockstep":
        assert s.samples == TICKS  # every tick
    else:
        assert s.samples >= 0.95 * TICKS, s.samples
    # The unattacked run ends 0.3 mm from the optimum (lockstep), ~1 mm (realtime).
    assert s.formation.final_error_m < 0.01
    assert s.formation.max_error_after_settle_m < 0.01
