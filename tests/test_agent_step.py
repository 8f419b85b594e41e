"""No crash on any state (issue 12, item 4; row 8): a coverage agent whose own pose was just
outside the region crashed (ValueError from the cell's LP) and its vehicle landed. The real
coverage planner, on a real session, is driven with own positions inside, on and outside the
region: every step gives a setpoint inside the region, holding where no cell can be had.
The session is an in-process peer: no router, no other process."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import zenoh
from feswarm.agents.pace import make_pace
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from feswarm.kernel import wire
from feswarm.kernel.counters import AgentCounters
from feswarm.kernel.inbox import Members
from feswarm.kernel.scenario import load_scenario, resolve_scenario, with_overrides
from tests.conftest import ROOT
from tests.test_pace import peer_session

SHORT = ROOT / "tests" / "scenarios" / "cov_short.toml"


@pytest.fixture(scope="module")
def planner():
    from feswarm.agents.coverage_planner import CoveragePlanner

    sc = with_overrides(load_scenario(resolve_scenario(str(SHORT))), dims=2)
    held: list[zenoh.Subscriber] = []
    with peer_session() as session:
        counters = AgentCounters()
        pace = make_pace(sc, counters, publish=lambda payload: None)  # nothing answered again
        p = CoveragePlanner(sc, session, "c1", wire.Rejects(logging.getLogger("test")),
                            Members(), pace, counters, held)
        session.put(wire.key_density(sc.name), wire.encode(wire.Density(
            sender="density", seq=0, t=0.0, version=1, valid_from=0, tick=100,
            components=[wire.GaussianComponent(weight=1.0, mean=(0.5, 0.5, 1.0),
                                               cov=(0.3, 0, 0, 0.3, 0, 1))])))
        assert p.wait_for_density(30.0)
        yield sc, p
        for h in held:
            h.undeclare()
        p.close()


coordinate = st.one_of(st.floats(-2.5, 2.5), st.sampled_from(
    [-2.0, 2.0, -2.0 - 1e-9, 2.0 + 1e-9, -2.0 + 1e-9, 2.0 - 1e-9, 100.0, -1e6, 0.0]))


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(x=coordinate, y=coordinate, tick=st.integers(0, 10))
def test_a_step_from_any_own_position_is_a_setpoint_inside_the_region(planner, x, y, tick):
    sc, p = planner
    own = wire.Pose(sender="plant", seq=tick, t=tick * 0.005, tick=tick, pos=(x, y, 1.0))
    sp = np.array(p.step(own))
    lo, hi = np.array(sc.region.lo), np.array(sc.region.hi)
    assert np.isfinite(sp).all() and (sp >= lo).all() and (sp <= hi).all(), (own.pos, sp)
