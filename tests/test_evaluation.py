"""The monitor's measure (Sec. 5.2): tracking error, settle time."""

import ast
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from feswarm.evaluation import formation_summary, settle_time, tracking_errors
from feswarm.scenario import load_scenario, resolve_scenario


def test_settle_time_rules():
    t = np.arange(10.0)
    err = np.array([5, 5, 5, 0.02, 0.005, 0.02, 0.005, 0.004, 0.003, 0.002])
    assert settle_time(t, err, t_from=2.0) == pytest.approx(4.0)  # last excursion at t=5
    assert settle_time(t, np.zeros(10), t_from=2.0) == 0.0
    assert settle_time(t, np.r_[np.zeros(9), 1.0], t_from=2.0) is None
    assert settle_time(t, np.zeros(10), t_from=20.0) is None


def test_errors_vanish_on_the_optimum_and_measure_distance_off_it():
    sc = load_scenario(resolve_scenario("formation"))
    w = np.array([[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    h = np.array([[-0.5, 0, 1.0], [0.0, 0, 1.0], [0.5, 0, 1.0]])
    y = np.empty((2, 5, 3))
    y[:, :2] = w  # scenario order: m1, m2, f1, f2, f3
    y[:, 2:] = h
    y[1, 3] += [0.0, 0.03, 0.04]  # f2 off by 5 cm at the second sample
    err, h_est = tracking_errors(sc, y)
    np.testing.assert_allclose(h_est[0], h, atol=1e-12)
    np.testing.assert_allclose(err, [[0, 0, 0], [0, 0.05, 0]], atol=1e-12)
    summary, _ = formation_summary(sc, np.array([13.0, 14.0]), y)
    assert summary["final_error_m"] == pytest.approx(0.05)
    assert summary["settle_time_s"] is None
    assert summary["per_follower"]["f1"]["settle_time_s"] == 0.0


PURE = ["agents/formation.py", "agents/trajectory.py", "agents/coverage.py",
        "plant/dynamics.py", "plant/lqr.py", "plant/fleet.py", "plant/params.py", "plant/mpc.py",
        "feswarm/optimum.py", "feswarm/graph.py", "feswarm/evaluation.py", "feswarm/region.py",
        "feswarm/safety.py", "feswarm/voronoi.py", "feswarm/density.py", "feswarm/tiles.py",
        "feswarm/demand.py", "feswarm/coverage_eval.py"]
ROOT = Path(__file__).resolve().parent.parent


def imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("mod", PURE)
def test_functional_core_does_no_io(mod):
    assert not imported_roots(ROOT / mod) & {"zenoh", "cflib", "time", "threading", "socket",
                                              "subprocess"}


@pytest.mark.parametrize("pkg,forbidden", [("agents", {"plant", "bridge"}),
                                           ("plant", {"agents", "bridge"}),
                                           ("bridge", {"agents", "plant"})])
def test_process_kinds_never_import_each_other(pkg, forbidden):
    for f in (ROOT / pkg).rglob("*.py"):
        assert not imported_roots(f) & forbidden, f
    assert importlib.util.find_spec(pkg) is not None
