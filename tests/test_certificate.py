"""The pre-flight certificate (`feswarm check`): each assumption the thesis' proofs rely on,
the number that decides it and its margin; scenarios that break one fail, naming it."""

from __future__ import annotations

import itertools
import subprocess
import sys

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.control.assumptions import controller_checks
from feswarm.kernel.assumptions import game_checks
from feswarm.kernel.certificate import Certificate, certificate
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.scenario import load_scenario, resolve_scenario
from feswarm.math.graph import components, on_master_path
from feswarm.tools.sampled_data import sampled_data_checks
from tests.conftest import ROOT

SEED = resolve_scenario("formation")


def edit(tmp_path, old: str, new: str, name: str = "s.toml"):
    text = SEED.read_text()
    assert old in text, old
    p = tmp_path / name
    p.write_text(text.replace(old, new, 1))
    return p


def static(path) -> Certificate:
    sc = load_scenario(path, assumptions=False)
    return certificate(sc.name, game_checks(sc) + controller_checks(sc), static_only=True)


def failing(cert: Certificate) -> dict[str, list]:
    out: dict[str, list] = {}
    for c in cert.failures:
        out.setdefault(c.assumption, []).append(c)
    return out


# -- the graph conditions of Assumption 6, against brute force ------------------------------

def simple_paths_through(node, masters, edges, nodes):
    """Brute force: some simple path between two different masters visits ``node``."""
    adj = {v: set() for v in nodes}
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    others = [v for v in nodes if v not in masters]
    for m1, m2 in itertools.permutations(masters, 2):
        for k in range(len(others) + 1):
            for mid in itertools.permutations(others, k):
                path = (m1, *mid, m2)
                if node in path and all(b in adj[a] for a, b in zip(path, path[1:])):
                    return True
    return False


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 3), st.integers(1, 4), st.data())
def test_on_master_path_agrees_with_brute_force(n_masters, n_followers, data):
    masters = [f"m{k}" for k in range(n_masters)]
    followers = [f"f{k}" for k in range(n_followers)]
    nodes = masters + followers
    pairs = list(itertools.combinations(nodes, 2))
    edges = data.draw(st.lists(st.sampled_from(pairs), unique=True, max_size=len(pairs)))
    for f in followers:
        assert on_master_path(f, masters, edges) == simple_paths_through(f, masters, edges,
                                                                         nodes)


def test_components_of_a_graph():
    assert components(["a", "b", "c", "d"], [("a", "b"), ("c", "d"), ("a", "x")]) == [
        ["a", "b"], ["c", "d"]]
    assert components(["a"], []) == [["a"]]


# -- the seed scenarios pass, with their margins -------------------------------------------

@pytest.mark.parametrize("name", ["formation", "coverage", "coverage2d"])
def test_the_seed_scenarios_pass_the_static_certificate(name):
    cert = static(resolve_scenario(name))
    assert cert.passed, cert.failures
    assert all(c.margin is not None and c.margin >= 0 for c in cert.checks
               if c.passed is not None)


def test_the_seed_formation_passes_lemma_9_with_its_margin():
    cert = static(SEED)
    (lemma9,) = [c for c in cert.checks if c.assumption == "Lemma 9" and c.relation == "<"]
    assert lemma9.value == 0.5 and lemma9.limit == pytest.approx(2 / (2 + 2 ** 0.5))
    assert lemma9.margin == pytest.approx(lemma9.limit - 0.5)


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_feswarm_check_prints_the_seed_certificate_with_the_sampled_data_margin(tmp_path):
    out = tmp_path / "cert.json"
    res = subprocess.run([sys.executable, "-m", "feswarm", "check", "formation", "--json",
                          str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "certificate: PASS" in res.stdout and "margin" in res.stdout
    cert = msgspec.json.decode(out.read_bytes(), type=Certificate)
    assert not cert.static_only and cert.passed
    (tau,) = [c for c in cert.checks if c.assumption.startswith("Sec. 2.3, sampled")]
    assert tau.value == 0.005 and tau.limit >= 0.01  # converges at twice the period at least


# -- each broken assumption fails, naming itself and its number ----------------------------

def test_mu_above_the_lemma_9_bound_fails(tmp_path):
    cert = static(edit(tmp_path, "mu = 0.5", "mu = 0.7"))
    (c,) = failing(cert)["Lemma 9"]
    assert c.value == 0.7 and c.limit == pytest.approx(0.5858, abs=1e-4) and c.margin < 0
    assert list(failing(cert)) == ["Lemma 9"]


def test_a_follower_not_connected_to_a_master_fails(tmp_path):
    # f3 hangs off f2 only: m1 - f1 - f2 - m2, and f2 - f3.
    cert = static(edit(tmp_path, '["f3", "m2"]]', '["f2", "m2"]]'))
    fails = failing(cert)
    assert [c.detail for c in fails["Assumption 6 (ii)"]] == ["f3"]
    assert "Lemma 9" not in fails  # L^II is still invertible: f3 reaches a master via f2
    # No path to a master at all: L^II singular (Lemma 8), G disconnected.
    cert = static(edit(tmp_path, 'edges = [["m1", "f1"], ["f1", "f2"], ["f2", "f3"], ["f3", '
                       '"m2"]]', 'edges = [["m1", "f1"], ["f1", "f2"], ["f2", "m2"]]'))
    fails = failing(cert)
    assert fails["Lemma 8"][0].value == pytest.approx(0.0, abs=1e-12)
    assert {c.what.split(" (")[0] for c in fails["Assumption 6 (i)"]} == {
        "the followers' graph G_I is connected", "the graph G is connected"}
    assert "f3" in fails["Assumption 6 (ii)"][0].detail


def test_the_optimum_outside_the_region_fails(tmp_path):
    # Both masters end at the region's y = 2 face, beyond the 0.1 m margin: so does the optimum.
    p = edit(tmp_path, "[12.5, -1.2, 1.5, 1.4]", "[12.5, -1.2, 1.98, 1.4]")
    p.write_text(p.read_text().replace("[12.5, 1.4, -1.3, 0.9]", "[12.5, 1.4, 1.98, 0.9]"))
    fails = failing(static(p))
    masters, optimum = fails["(4.6), U = FR"]
    assert "masters" in masters.what and masters.value == pytest.approx(-0.08)
    assert "optimum" in optimum.what and optimum.value == pytest.approx(-0.08)
    assert "t = 12.50 s" in optimum.detail


def test_an_mpc_terminal_cost_that_fails_assumption_5_fails(tmp_path):
    p = edit(tmp_path, 'controller = "lqr"', 'controller = "mpc"')
    assert static(p).passed
    p.write_text(p.read_text().replace("[plant.lqr]", '[plant.mpc]\nterminal_cost = "stage"\n\n'
                                       "[plant.lqr]"))
    fails = failing(static(p))
    (c,) = fails["Assumption 5 (iv)"]
    assert "K_J" in c.what and c.value > 1.0 and c.margin < 0
    assert list(fails) == ["Assumption 5 (iv)"]


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_tau_beyond_the_empirical_margin_fails(tmp_path):
    """At a 0.2 s planner period the held LQR command loses the vehicles: the static checks
    pass, the sampled-data sweep does not."""
    p = edit(tmp_path, "tau_s = 0.005", "tau_s = 0.2")
    assert static(p).passed
    sc = load_scenario(p, assumptions=False)
    (tau, *_) = sampled_data_checks(sc)
    assert tau.passed is False and tau.value == 0.2
    assert "diverged" in tau.detail


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_feswarm_check_exits_non_zero_and_run_refuses_unless_forced(tmp_path):
    bad = edit(tmp_path, "mu = 0.5", "mu = 0.7")
    res = subprocess.run([sys.executable, "-m", "feswarm", "check", str(bad), "--static"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == ExitStatus.CERTIFICATE, res.stdout + res.stderr
    assert "FAIL" in res.stdout and "Lemma 9" in res.stdout and "0.7 < 0.5858" in res.stdout
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "feswarm", "run", "--no-plots",
                          str(bad), "--out", str(out),
                          "--no-progress"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == ExitStatus.CERTIFICATE, res.stdout + res.stderr
    assert "--force" in res.stderr and not (out / "summary.json").exists()
    res = subprocess.run([sys.executable, "-m", "feswarm", "run", "--no-plots",
                          str(bad), "--out", str(out),
                          "--no-progress", "--force", "--duration", "0.5"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    s = msgspec.json.decode((out / "summary.json").read_bytes())
    assert s["certificate"]["passed"] is False
    assert [c["assumption"] for c in s["certificate"]["checks"] if c["passed"] is False] == [
        "Lemma 9"]


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_feswarm_sweep_maps_tau_and_mu_with_the_lemma_9_bound(tmp_path):
    """A small grid: the seed's own cell converges, a step size three times Lemma 9's bound
    does not, and a 0.2 s period loses the vehicles whatever the step size."""
    out = tmp_path / "sweep"
    res = subprocess.run([sys.executable, "-m", "feswarm", "sweep", "formation", "--taus",
                          "0.005,0.2", "--mus", "0.5,1.757", "--out", str(out)], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    table = msgspec.json.decode((out / "sweep.json").read_bytes())
    assert table["lemma9_bound"] == pytest.approx(0.5858, abs=1e-4)
    assert table["taus_s"] == [0.005, 0.2] and table["mus"] == [0.5, 1.757]
    (seed, big_mu), (slow, slow_big) = table["final_error_m"]
    assert seed < 1e-6 and table["settle_time_s"][0][0] < 2.0
    assert big_mu > 0.01 and table["settle_time_s"][0][1] is None
    assert slow is None and slow_big is None  # diverged
    assert (out / "sweep.png").stat().st_size > 10_000


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_the_2d_coverage_seed_passes_its_sampled_data_margin():
    """Coverage's sweep flies the agents' Lloyd steps on their exact cells: the seed ends
    within 1 cm up to 16 times its period, and a 0.16 s period loses the vehicles."""
    sc = load_scenario(resolve_scenario("coverage2d"), assumptions=False)
    (tau, time_scales) = sampled_data_checks(sc)
    assert tau.passed and tau.value == 0.005 and tau.limit == pytest.approx(0.08)
    assert "tau 0.16: diverged" in tau.detail and time_scales.passed is None


def test_a_runs_certificate_has_the_controllers_checks_only_where_they_flew():
    """A plant's run, or a bridge in rates mode (its vehicles report the LQR or MPC with the
    firmware's rate loop), carries the local controllers' checks; a bridge in position mode
    (the firmware's PID flies) the game's only."""
    from feswarm.monitor.writer import run_certificate

    sc = load_scenario(resolve_scenario("formation"))

    def parts(procs, flown=None):
        return {c.part for c in run_certificate(sc, procs, flown).checks}

    assert "plant" in parts({"plant/plant": None})
    assert "plant" in parts({"bridge/bridge": None}, {v: "lqr+crazyflie-rate-loop"
                                                      for v in sc.ids})
    assert "plant" not in parts({"bridge/bridge": None}, {v: "crazyflie-firmware-pid"
                                                          for v in sc.ids})
