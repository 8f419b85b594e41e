"""The monitor's measure (Sec. 5.2): tracking error, settle time."""

import ast
import importlib.util
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.monitor.evaluation import formation_summary, settle_time, tracking_errors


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


PURE = ["agents/formation.py", "agents/coverage.py", "feswarm/control/assumptions.py",
        "feswarm/kernel/assumptions.py", "feswarm/kernel/certificate.py",
        "plant/dynamics.py", "feswarm/control/lqr.py", "plant/fleet.py",
        "feswarm/control/params.py",
        "feswarm/control/mpc.py",
        "feswarm/monitor/evaluation.py", "feswarm/kernel/region.py", "feswarm/kernel/safety.py",
        "feswarm/kernel/tiles.py", "feswarm/kernel/demand.py", "feswarm/monitor/coverage_eval.py",
        "feswarm/control/delay_margin.py", "bridge/platforms.py", "bridge/thrust.py",
        "bridge/radio_plan.py"]
ROOT = Path(__file__).resolve().parent.parent
#: The math package is the functional core as a whole.
PURE += sorted(str(p.relative_to(ROOT)) for p in (ROOT / "feswarm" / "math").rglob("*.py"))


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


def imported_roots(path: Path) -> set[str]:
    return {m.split(".")[0] for m in imported_modules(path)}


@pytest.mark.parametrize("mod", PURE)
def test_functional_core_does_no_io(mod):
    assert not imported_roots(ROOT / mod) & {"zenoh", "cflib", "time", "threading", "socket",
                                              "subprocess"}


KINDS = {"agents": "feswarm.agents", "plant": "feswarm.plant", "bridge": "feswarm.bridge"}


@pytest.mark.parametrize("folder", sorted(KINDS))
def test_process_kinds_never_import_each_other(folder):
    forbidden = {pkg for name, pkg in KINDS.items() if name != folder}
    for f in (ROOT / folder).rglob("*.py"):
        bad = {m for m in imported_modules(f) for pkg in forbidden
               if m == pkg or m.startswith(pkg + ".")}
        assert not bad, f"{f} imports {bad}"
    assert importlib.util.find_spec(KINDS[folder]) is not None


@pytest.mark.parametrize("path", sorted(str(p.relative_to(ROOT)) for p in (
    ROOT / "feswarm" / "kernel").rglob("*.py")))
def test_the_kernel_depends_only_on_the_math(path):
    # The one exception: a scenario's [[faults]] are decoded by the faults package's spec
    # (feswarm.faults.spec), a configuration leaf that depends on the kernel's config and
    # units alone (the test below), so that the faults live in one package.
    mods = {m for m in imported_modules(ROOT / path) if m.startswith("feswarm")}
    assert all(m.startswith(("feswarm.kernel", "feswarm.math")) or m in (
        "feswarm.scenarios", "feswarm.faults.spec") for m in mods), mods


def test_the_fault_spec_the_kernel_reads_depends_on_the_kernels_config_alone():
    mods = {m for m in imported_modules(ROOT / "feswarm/faults/spec.py")
            if m.startswith("feswarm")}
    # (the scenario schema only for its type annotations, under TYPE_CHECKING)
    assert mods <= {"feswarm.kernel.config", "feswarm.kernel.units",
                    "feswarm.kernel.scenario_schema"}, mods


@pytest.mark.parametrize("path", sorted(str(p.relative_to(ROOT)) for p in (
    ROOT / "feswarm" / "math").rglob("*.py")))
def test_the_math_depends_on_nothing_of_feswarm(path):
    assert not {m for m in imported_modules(ROOT / path) if m.startswith("feswarm")}


def test_the_comparison_figure_shows_sub_millimetre_errors_on_a_log_scale():
    """Issue 13: on a linear axis a 0.17 mm limit cycle beside a 1e-9 m convergence looks
    the same; the lower row is logarithmic and reaches down to the smallest error drawn."""
    from feswarm.kernel.scenario import load_scenario, resolve_scenario
    from feswarm.monitor.plots import comparison_figure

    sc = load_scenario(resolve_scenario("formation"))
    t = np.linspace(0.0, 25.0, 501)
    exact = np.column_stack([0.1 * np.exp(-t)] * 3) + 1e-9
    cycle = exact + 1.7e-4 * (1 + np.sin(t))[:, None]
    fig = comparison_figure(sc, {"lqr": (t, exact), "mpc": (t, cycle)})
    axes = np.array(fig.axes).reshape(2, 2)
    assert [a.get_yscale() for a in axes[0]] == ["linear", "linear"]
    assert [a.get_yscale() for a in axes[1]] == ["log", "log"]
    bottom, top = axes[1][0].get_ylim()
    assert bottom <= 1e-9 and top >= 0.1
    assert len(axes[1][1].get_lines()) == len(sc.followers) + 1  # the followers and t_max


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 2), st.floats(0.1, 0.9))
def test_a_cells_section_lies_in_the_cell_and_on_the_plane(seed, axis, where):
    """The 3D cells figure cuts each cell by a plane: the section's points are on the plane
    and inside the cell (its hull), and a plane that misses the cell gives none."""
    import scipy.spatial

    from feswarm.monitor.coverage_eval import cells
    from feswarm.monitor.coverage_plots import section

    rng = np.random.default_rng(seed)
    lo, hi = np.zeros(3), np.ones(3)
    for cell in cells(rng.uniform(lo, hi, size=(6, 3)), lo, hi):
        pts = section(cell, axis, where)
        inside = cell[:, axis].min() < where < cell[:, axis].max()
        assert (pts is not None) == inside
        if pts is None:
            continue
        assert np.allclose(pts[:, axis], where)
        hull = scipy.spatial.Delaunay(cell)
        assert np.all(hull.find_simplex(pts, tol=1e-9) >= 0)
    assert section(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), 2, 2.0) is None


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_feswarm_figures_writes_every_figure_and_its_claims(tmp_path):
    """Short runs (3 s): every figure and the claims table are written; the claims are
    decided by the runs' numbers, so a formation that has not converged yet says NO."""
    import json
    import subprocess
    import sys

    out = tmp_path / "figs"
    res = subprocess.run([sys.executable, "-m", "feswarm", "figures", "--out", str(out),
                          "--duration", "3", "--coverage-dims", "2"], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    for name in ("fig5_2a_trajectories_lqr", "fig5_2b_positions_lqr", "fig5_3a_trajectories_mpc",
                 "fig5_3b_positions_mpc", "fig5_4a_tracking_error_lqr",
                 "fig5_4b_tracking_error_mpc", "fig5_5_coverage_tracking_mpc"):
        assert (out / f"{name}.png").stat().st_size > 10_000, name
    rows = json.loads((out / "claims.json").read_text())
    assert [r["figure"] for r in rows] == ["5.2", "5.4a", "5.3", "5.4b", "5.4", "5.5"]
    converged = {r["controller"]: r["holds"] for r in rows if r["figure"] in ("5.2", "5.3")}
    assert converged == {"lqr": False, "mpc": False}  # 3 s: the masters still move
    assert "| 5.5 | mpc |" in (out / "claims.md").read_text()
