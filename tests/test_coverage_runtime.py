"""Coverage runtime pieces: spatial tiles, the demand and its wire form, coverage scenarios,
and the ground truth of the monitor on known cases."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.kernel import wire
from feswarm.kernel.demand import demand_message, density_at, mixture_from_message
from feswarm.kernel.scenario import ScenarioError, load_scenario, resolve_scenario, with_overrides
from feswarm.kernel.tiles import grid_shape, tile_of, tiles_meeting_ball
from feswarm.math.density import GaussianMixture
from feswarm.monitor.coverage_eval import centroids_and_cost, eval_indices, lloyd_truth

LO, HI = np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.0])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), r=st.floats(0.05, 6.0), tile=st.sampled_from([0.3, 0.5, 1.0]),
       dims=st.sampled_from([2, 3]))
def test_tiles_meeting_a_ball_hold_every_point_in_it_and_only_tiles_that_meet_it(seed, r, tile,
                                                                               dims):
    rng = np.random.default_rng(seed)
    c = rng.uniform(LO, HI)
    got = tiles_meeting_ball(c, r, LO, HI, tile, dims)
    # Every vehicle within r (in the coverage space) is in a subscribed tile.
    pts = rng.uniform(LO, HI, size=(400, 3))
    near = np.linalg.norm((pts - c)[:, :dims], axis=1) <= r
    for p in pts[near]:
        t = tile_of(p, LO, HI, tile)
        assert (t if dims == 3 else (t[0], t[1], None)) in got
    # ... and every subscribed tile meets the ball (no traffic from tiles that cannot matter).
    n = grid_shape(LO, HI, tile)
    for t in got:
        t_lo = LO[:dims] + np.array(t[:dims]) * tile
        nearest = np.clip(c[:dims], t_lo, t_lo + tile)
        assert np.linalg.norm(nearest - c[:dims]) <= r + 1e-12
        assert all(0 <= t[a] < n[a] for a in range(dims))


def test_a_position_outside_the_region_goes_to_the_nearest_tile():
    assert tile_of(np.array([-9.0, 9.0, 1.0]), LO, HI, 1.0) == (0, 3, 1)


def test_the_density_survives_the_wire_and_matches_the_scenario():
    sc = load_scenario(resolve_scenario("coverage"))
    for t in (0.0, 6.0, 12.5, 30.0):
        msg = demand_message(sc.density, t, sender="density", seq=3, version=7)
        back = wire.decode(wire.Density, wire.encode(msg), "k", wire.Rejects(_log()))
        for dims in (2, 3):
            a, b = mixture_from_message(back, dims), density_at(sc.density, t, dims)
            np.testing.assert_allclose(a.means, b.means)
            np.testing.assert_allclose(a.covs, b.covs)
            assert a.uniform == b.uniform == sc.density.uniform
    # Keyframes are interpolated: halfway through the first segment, the mean is halfway.
    k0, k1 = sc.density.components[0].keyframes[:2]
    mid = density_at(sc.density, (k0.t + k1.t) / 2, 3)
    np.testing.assert_allclose(mid.means[0], (np.array(k0.mean) + np.array(k1.mean)) / 2)
    # After the last keyframe it stops.
    np.testing.assert_allclose(density_at(sc.density, 25.0, 3).means,
                               density_at(sc.density, 99.0, 3).means)


def _log():
    import logging

    return logging.getLogger("test")


def test_a_density_that_is_not_positive_definite_is_rejected_by_name():
    bad = wire.Density(sender="x", seq=0, t=0.0, version=1, components=[
        wire.GaussianComponent(weight=1.0, mean=(0.0, 0.0, 1.0), cov=(1.0, 0, 0, 1.0, 0, 1.0)),
        wire.GaussianComponent(weight=1.0, mean=(0.0, 0.0, 1.0), cov=(1.0, 2.0, 0, 1.0, 0, 1.0))])
    with pytest.raises(ValueError, match=r"components\[1\].cov"):
        mixture_from_message(bad, 3)
    rejects = wire.Rejects(_log())
    raw = msgspec.msgpack.encode({"sender": "x", "seq": 0, "t": 0.0, "version": 1,
                                  "components": [[1.0, [0.0, 0.0, float("nan")], [1] * 6]]})
    assert wire.decode(wire.Density, raw, "k", rejects) is None
    assert rejects.total == 1


def _no_components(text: str) -> str:
    i, j = text.index("[[density.components]]"), text.index("[plant]")
    return text[:i] + text[j:]


@pytest.mark.parametrize("edit, field", [
    (lambda s: s.replace('id = "c1"\n', 'id = "c1"\nrole = "master"\n'), "vehicles[0].role"),
    (lambda s: s + '\n[graph]\nedges = [["c1", "c2"]]\n', "graph.edges"),
    (lambda s: s.replace("dims = 3", "dims = 2").replace("altitude_m = 1.0", "altitude_m = 3.5"),
     "coverage.altitude_m"),
    (lambda s: s.replace("dims = 3", "dims = 2").replace("[1.5, -1.5, 0.8]", "[-1.5, -1.5, 1.4]"),
     "vehicles[1].initial"),
    (lambda s: _no_components(s).replace("uniform = 0.005", "uniform = 0.0"), "density"),
])
def test_coverage_scenario_errors_name_the_field(tmp_path, edit, field):
    text = resolve_scenario("coverage").read_text()
    bad = edit(text)
    assert bad != text
    path = tmp_path / "bad.toml"
    path.write_text(bad)
    with pytest.raises(ScenarioError) as e:
        load_scenario(path)
    assert f"`{field}`" in str(e.value)


def test_dims_override_applies_to_coverage_only():
    cov = load_scenario(resolve_scenario("coverage"))
    assert with_overrides(cov, dims=2).coverage.dims == 2
    with pytest.raises(ScenarioError, match="--dims"):
        with_overrides(load_scenario(resolve_scenario("formation")), dims=2)


def test_eval_indices_sample_each_period_and_the_last():
    t = np.arange(0, 1.0001, 0.005)
    idx = eval_indices(t, 0.1)
    assert idx[-1] == len(t) - 1
    np.testing.assert_allclose(np.diff(t[idx[:-1]]), 0.1, atol=1e-9)


UNIFORM = GaussianMixture(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2, 2)), 1.0)


def test_lloyd_on_a_uniform_square_with_four_agents_reaches_the_quadrant_centroids():
    lo, hi = np.array([0.0, 0.0]), np.array([2.0, 2.0])
    y = np.array([[0.2, 0.3], [1.7, 0.1], [0.4, 1.9], [1.6, 1.4]])
    z = lloyd_truth(y, UNIFORM, lo, hi, 60)
    want = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5]])
    np.testing.assert_allclose(z, want, atol=1e-6)
    c, cost = centroids_and_cost(want, UNIFORM, lo, hi)
    np.testing.assert_allclose(c, want, atol=1e-12)  # a CVT is a fixed point
    # H of the CVT: four squares of side 1, each contributing 2 * 1/12 (uniform density 1).
    assert cost == pytest.approx(4 * 2 / 12, rel=1e-12)


def test_lloyd_with_two_agents_in_a_box_reaches_the_half_box_centroids():
    lo, hi = np.array([-2.0, -1.0, 0.0]), np.array([2.0, 1.0, 2.0])
    uniform3 = GaussianMixture(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 3)), 1.0)
    y = np.array([[-0.3, 0.2, 0.7], [0.4, -0.1, 1.4]])
    z = lloyd_truth(y, uniform3, lo, hi, 80)
    np.testing.assert_allclose(z, [[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0]], atol=1e-6)
