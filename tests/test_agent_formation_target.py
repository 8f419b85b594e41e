"""The formation target of one vehicle (agents/formation.py, ``formation_target``), the one
master/follower dispatch the distributed agent and the in-process flights share: a master
is on its trajectory w_j(t); a follower's step is Algorithm 1's, inside U_i and the ball
Q(y_i, nu), equal to the numpy reference; iterated synchronously on every follower it reaches
the optimal formation (4.6)."""

from __future__ import annotations

import numpy as np
from feswarm.agents.formation import (
    Follower,
    Master,
    formation_role,
    formation_target,
    ppgd_step,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.kernel.assumptions import lemma9_bound
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.math.graph import laplacian_blocks
from feswarm.math.optimum import optimal_formation
from feswarm.math.trajectory import trajectory_point_floats

SC = load_scenario(resolve_scenario("formation"))
LO, HI = tuple(map(float, SC.region.lo)), tuple(map(float, SC.region.hi))

coordinate = st.floats(-5.0, 5.0, allow_nan=False)
point = st.tuples(coordinate, coordinate, coordinate)


@settings(max_examples=200, deadline=None)
@given(y_i=point, y_nbr=st.lists(point, min_size=0, max_size=4),
       mu=st.floats(0.0, 1.0), nu=st.floats(1e-3, 0.5))
def test_a_followers_target_is_algorithm_1s_step_inside_the_region_and_the_ball(
        y_i, y_nbr, mu, nu):
    role = Follower(mu, nu, LO, HI)
    z = np.array(formation_target(role, y_i, y_nbr, t=0.0))
    lo, hi = np.array(LO), np.array(HI)
    centre = np.clip(y_i, lo, hi)
    assert (z >= lo - 1e-12).all() and (z <= hi + 1e-12).all(), z
    assert np.linalg.norm(z - centre) <= nu + 1e-9
    ref = ppgd_step(np.array(y_i), np.array(y_nbr).reshape(-1, 3), mu=mu, nu=nu, lo=lo, hi=hi)
    np.testing.assert_allclose(z, ref, rtol=0, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(t=st.floats(-1.0, 30.0), y_i=point)
def test_a_master_is_on_its_trajectory_whatever_it_measures(t, y_i):
    for uav in SC.masters:
        role = formation_role(SC, uav)
        assert isinstance(role, Master) and role.waypoints
        want = trajectory_point_floats(role.waypoints, t, smooth=role.smooth)
        assert formation_target(role, y_i, [], t) == want
    still = Master((), True, (1.0, 2.0, 0.5))
    assert formation_target(still, y_i, [], t) == (1.0, 2.0, 0.5)  # no trajectory: holds


def test_iterated_on_every_follower_it_reaches_the_optimal_formation_4_6():
    """Ideal tracking (y = u): Algorithm 1 run synchronously from the initial positions,
    with the masters at their final positions, converges to (4.6) (Lemma 9's mu)."""
    assert SC.planner.mu < lemma9_bound(SC)
    roles = {v.id: formation_role(SC, v.id) for v in SC.vehicles}
    t_end = SC.duration_s
    y = {v.id: tuple(map(float, v.initial)) for v in SC.vehicles}
    for _ in range(4000):
        y = {i: formation_target(roles[i], y[i], [y[j] for j in SC.neighbours(i)], t_end)
             if isinstance(roles[i], Follower) else formation_target(roles[i], y[i], [], t_end)
             for i in y}
    l_ii, l_mi = laplacian_blocks(SC.followers, SC.masters, [tuple(e) for e in SC.graph.edges])
    w = np.array([y[m] for m in SC.masters])
    best = optimal_formation(l_ii, l_mi, w)
    got = np.array([y[f] for f in SC.followers])
    assert np.abs(got - best).max() < 1e-9, (got, best)
