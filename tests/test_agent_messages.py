"""The messages each agent receives and sends, counted by kind in its status (summary.json):
a formation agent's grow with its graph neighbours, not with the swarm."""

from __future__ import annotations

import pytest

from feswarm.kernel.scenario import load_scenario, resolve_scenario
from tests.conftest import finish

pytestmark = pytest.mark.multiprocess


def test_formation_agents_count_one_pose_per_neighbour_and_one_setpoint_per_tick(swarm,
                                                                                tmp_path):
    out = tmp_path / "out"
    swarm.formation(out, "--duration", "1")
    s = finish(swarm, out, timeout=240)
    sc = load_scenario(resolve_scenario("formation"))
    ticks = 201  # 1 s at 200 Hz, the last pose answered too
    for v in sc.vehicles:
        a = s.processes[f"agent/{v.id}"].agent
        nbrs = sc.neighbours(v.id) if v.role == "follower" else []
        assert a.steps == ticks, (v.id, a)
        # Its own pose and each neighbour's, once per tick: nobody else's.
        assert a.poses_in == ticks * (1 + len(nbrs)), (v.id, a)
        assert a.setpoints_out == ticks and a.densities_in == 0 and a.queries_out == 0
        assert a.statuses_out >= 2  # starting and done, at least
        assert a.msgs_in == a.poses_in + a.others_in
        assert a.msgs_out == a.setpoints_out + a.statuses_out
        # Run states and liveliness changes: a handful in a whole run, not per tick.
        assert a.others_in < ticks / 10, (v.id, a)
        assert 0 < a.loop_cpu_ms <= a.cpu_ms
        # Its peak resident memory: an interpreter with zenoh and numpy holds tens of MB.
        assert 20_000 < a.rss_peak_kb < 1_000_000, (v.id, a)
    plant = s.processes["plant/plant"].host
    assert plant is not None and plant.rss_peak_kb > a.rss_peak_kb  # numba and scipy too
