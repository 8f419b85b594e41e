"""The scale benchmark's scenarios (bench/scale_scenarios.py): every one it runs is a valid
scenario of this feswarm, the chain starts on the optimum the monitor computes, and the
chosen durations cover the settle time of the benchmark's own model.

No smoke test of ``bench_scale.py --quick`` here: one run of it (a floor of 5 processes and
a formation run of 7) took 65-103 s on the shared 2-core machine, above the 60 s a test may
cost; run it by hand."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from feswarm.kernel.scenario import load_scenario
from feswarm.math.graph import laplacian_blocks
from feswarm.math.optimum import optimal_formation

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

import bench_scale  # noqa: E402
import scale_scenarios as ss  # noqa: E402


@pytest.mark.parametrize("n", bench_scale.FORMATION_SIZES)
def test_chain_is_a_valid_scenario_starting_on_the_monitors_optimum(tmp_path: Path,
                                                                    n: int) -> None:
    path = tmp_path / "chain.toml"
    path.write_text(ss.formation_chain(n, ss.chain_duration_s(n), f"chain{n}"))
    sc = load_scenario(path)
    assert len(sc.masters) == 2 and len(sc.followers) == n - 2
    assert sc.t_max_s == ss.MASTERS_MOVE_S
    l_ii, l_mi = laplacian_blocks(sc.followers, sc.masters, sc.graph.edges)
    final_w = np.array([sc.vehicle(m).trajectory[-1][1:] for m in sc.masters])
    start = np.array([sc.vehicle(f).initial for f in sc.followers])
    # Written to 0.1 mm in the TOML.
    np.testing.assert_allclose(start, optimal_formation(l_ii, l_mi, final_w), atol=1e-4)
    assert [sc.vehicle(v).id for v in ss.chain_order(n)] == ss.chain_order(n)


@pytest.mark.parametrize("n", [5, 10])
def test_chain_duration_covers_the_models_settle_time(n: int) -> None:
    settle = ss.chain_settle_ticks(n - 2) * ss.TAU_S
    assert ss.MASTERS_MOVE_S < settle < ss.chain_duration_s(n)
    # Longer chains settle later (the slowest mode decays with lambda_min of the path).
    assert ss.chain_settle_ticks(n - 2) < ss.chain_settle_ticks(2 * n)


@pytest.mark.parametrize(("n", "dims"), [(n, 2) for n in bench_scale.COVERAGE_2D_SIZES]
                         + [(n, 3) for n in bench_scale.COVERAGE_3D_SIZES])
def test_coverage_swarm_is_a_valid_scenario(tmp_path: Path, n: int, dims: int) -> None:
    path = tmp_path / "cov.toml"
    path.write_text(ss.coverage_swarm(n, dims, bench_scale.coverage_duration_s(n, dims),
                                      f"cov{dims}d{n}"))
    sc = load_scenario(path)
    assert len(sc.vehicles) == n and sc.coverage.dims == dims
    assert sc.duration_s == bench_scale.COVERAGE_DURATION_S[dims][n]


def test_a_demand_of_32_components_is_a_valid_scenario_of_mass_1(tmp_path: Path) -> None:
    path = tmp_path / "cov.toml"
    path.write_text(ss.coverage_swarm(32, 2, 3.0, "cov2d32k32", components=32))
    sc = load_scenario(path)
    comps = sc.density.components
    assert len(comps) == 32 and sum(c.weight for c in comps) == pytest.approx(1.0)
    lo, hi = sc.region.lo, sc.region.hi
    assert all(lo[0] < c.keyframes[0].mean[0] < hi[0] and lo[1] < c.keyframes[0].mean[1] < hi[1]
               for c in comps)
    # The same demand every time (the benchmark's rows compare across runs).
    assert ss.coverage_swarm(32, 2, 3.0, "x", components=32) == ss.coverage_swarm(
        32, 2, 3.0, "x", components=32)
    case = bench_scale.Case("coverage", 2, 32, "lockstep", 3.0, 32)
    assert (case.label, case.name) == ("coverage 2D, 32 components", "cov2d32k32")


def test_cases_follow_the_options() -> None:
    def cases(*argv: str) -> list[tuple[str, int, str]]:
        args = bench_scale.parser().parse_args(list(argv))
        return [(c.label, c.n, c.clock) for c in bench_scale.cases(args)]

    assert cases("--quick", "--kinds", "formation", "--clock", "lockstep") == [
        ("formation", 5, "lockstep")]
    full = cases()
    assert [n for lbl, n, clk in full if lbl == "formation" and clk == "lockstep"] == list(
        bench_scale.FORMATION_SIZES)
    assert max(n for lbl, n, clk in full if lbl == "coverage 3D" and clk == "realtime") == 4
    with pytest.raises(SystemExit):
        cases("--kinds", "swarm")


def test_replot_gives_back_the_table_of_a_written_scale_json(tmp_path: Path) -> None:
    case = bench_scale.Case("formation", 3, 5, "lockstep", 6.0)
    row = bench_scale.Row(case=case, ok=True, exit_code=0, wall_s=29.0, ticks=1200,
                          ms_per_tick=8.2, agent_cpu_ms_per_step=0.51,
                          plant_cpu_ms_per_tick=2.1, physics_ms_per_tick=0.2,
                          msgs_in_per_agent_tick=3.0, msgs_out_per_agent_tick=1.0,
                          final_error_m=9.3e-4, spacing_m=2.55, spacing_spread_m=1e-6,
                          agent_rss_mb=62.5, agents_rss_sum_mb=312.0, plant_rss_mb=180.2,
                          floor={"ms_per_tick": 5.6, "agent_cpu_ms_per_step": 0.35,
                                 "host_cpu_ms_per_tick": 0.67, "agent_rss_mb": 45.9})
    table = bench_scale.write_results(tmp_path / "a", [row], {5: row.floor}, "cmd", (1.0, 2.0))
    again = bench_scale.replot(tmp_path / "a" / "scale.json", tmp_path / "b")
    assert again == table
    assert "| formation | 5 | lockstep | 6 s | 8.20 (5.60) | 0.510 (0.350) |" in table
    assert "| 3.00 / 1.00 |" in table and "error 0.93 mm" in table
    assert "| 62 (46) / 312 / 180 / n/a |" in table  # the monitor's status never seen
    assert (tmp_path / "b" / "scale.png").read_bytes()[:4] == b"\x89PNG"
