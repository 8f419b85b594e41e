"""Coverage end to end: router, plant, density driver, one agent process per UAV and the
monitor, over real Zenoh sessions on loopback, lockstep at 200 Hz. Assertions are the
thesis' measure (Sec. 5.4) and the centroid gap; the 16-agent run measures the inbound pose
traffic of spatial sensing against all-to-all."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from feswarm.kernel import wire
from feswarm.kernel.scenario import load_scenario, resolve_scenario, with_overrides
from tests.conftest import ROOT, finish
from tests.test_fuzz import gated_run

pytestmark = pytest.mark.multiprocess

SHORT = str(ROOT / "tests" / "scenarios" / "cov_short.toml")


def check_converged(s: dict, dims: int) -> None:
    assert s.kind == "coverage" and s.coverage.dims == dims
    assert s.samples == 2401  # every tick of 12 s at 200 Hz, measured by the monitor
    assert s.coverage.centroid_gap_m < 0.01, s.coverage.per_agent
    assert s.coverage.final_error_m < 0.02, s.coverage.per_agent
    assert s.coverage.settle_time_s is not None
    for name, p in s.processes.items():
        if name.startswith("agent/"):
            assert p.agent.sensing_misses == 0 and p.agent.coincident == 0, (name, p)
            assert p.agent.steps == s.samples, (name, p)  # one step per pose, the last too
    # Four agents: everyone is everyone's neighbour, so the spatial rate is the all-to-all one.
    assert s.coverage.inbound_pose_msgs_per_agent_per_s == pytest.approx(3 * 200, rel=0.02)
    rho = s.coverage.final_density  # the demand at the end, as the density driver sent it
    assert len(rho.weights) == len(rho.means) == len(rho.covs) > 0
    pos = np.array([p.pos for p in s.final_positions])
    lo, hi = np.array(s.region.lo), np.array(s.region.hi)
    assert np.all((pos >= lo) & (pos <= hi))
    if dims == 2:
        np.testing.assert_allclose(pos[:, 2], 1.0, atol=0.01)  # the plane z = altitude


def test_coverage_2d_converges_to_a_centroidal_configuration_despite_garbage(swarm, tmp_path):
    out = tmp_path / "out"
    good = msgspec.msgpack.encode({"sender": "plant", "seq": 0, "t": 0.0, "tick": 0,
                                   "pos": [0.0, 0.0, 1.0]})
    bad = [b"", b"\xc1", good[:-3], msgspec.msgpack.encode([1, "two", None]),
           # A version within the run's (feswarm.kernel.order), so that the covariance is
           # what refuses it.
           msgspec.msgpack.encode({"sender": "density", "seq": 1, "t": 0.0, "version": 10**4,
                                   "components": [[1.0, [0.0, 0.0, 1.0], [1, 5, 0, 1, 0, 1]]]})]
    batch = [(key, payload) for _ in range(100) for payload in bad
             for key in (wire.key_density("covshort"), wire.key_space("covshort", "1/1/2"))]
    sent = len(batch) // 2
    # Paced by the run's ticks, not the wall clock (tests/test_fuzz.py's TickGate): two a
    # tick, out by tick 500 of 2400, whatever the machine's speed.
    sc = with_overrides(load_scenario(resolve_scenario(SHORT)), dims=2)
    s, _ = gated_run(swarm, out, SHORT, sc, ("--dims", "2"), "c1", batch, per_tick=2,
                     plots=True)
    check_converged(s, 2)
    for a in ("c1", "c2", "c3", "c4"):
        agent = s.processes[f"agent/{a}"]
        # Every agent gets the density garbage (the not positive definite one too).
        assert agent.rejects["Density: not positive definite"] == 100
        assert agent.rejected >= sent
    for f in ("tracking_error.png", "cost.png", "cells.png", "timeseries.csv"):
        assert (out / f).stat().st_size > 0


def test_coverage_3d_converges_to_a_centroidal_configuration(swarm, tmp_path):
    out = tmp_path / "out"
    swarm.experiment(out, "--dims", "3", scenario=SHORT)
    s = finish(swarm, out)
    check_converged(s, 3)
    assert s.rejected_messages == 0


def test_sixteen_agents_receive_the_poses_of_their_neighbours_not_of_everyone(swarm, tmp_path):
    out = tmp_path / "out"
    swarm.experiment(out, scenario=str(ROOT / "tests" / "scenarios" / "cov16.toml"))
    s = finish(swarm, out)
    all_to_all = s.coverage.all_to_all_pose_msgs_per_agent_per_s
    assert all_to_all == 15 * 200
    rates = s.coverage.inbound_pose_msgs_per_s_by_agent
    assert len(rates) == 16
    # Each agent hears the vehicles in the tiles around its sensing ball (Algorithm 2's
    # 2 max ||p_i - q||), not the other 15: a fraction of all-to-all, and never all of it.
    assert np.mean(list(rates.values())) < 0.65 * all_to_all, rates
    assert max(rates.values()) < 0.9 * all_to_all, rates
    for name, p in s.processes.items():
        if name.startswith("agent/"):
            assert p.agent.sensing_misses == 0, (name, p)
            # ... and the vehicles it heard each tick are few: its Voronoi neighbourhood.
            assert p.agent.sensed <= 9, (name, p)
