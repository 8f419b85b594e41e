"""`feswarm new`: a commented scenario to start from, that loads, passes its certificate and
converges as written."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from feswarm.kernel.assumptions import closest_pair, game_checks
from feswarm.kernel.certificate import certificate
from feswarm.kernel.scenario import ScenarioError, load_scenario
from feswarm.monitor.evaluation import formation_summary
from feswarm.tools.new import formation_text, load_text, parse_region, refuse_crowded
from feswarm.tools.sampled_data import fly_formation
from tests.conftest import ROOT, read_summary


def new(*args, cwd=ROOT, timeout=120):
    return subprocess.run([sys.executable, "-m", "feswarm", "new", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_a_new_formation_passes_its_certificate_and_converges_as_written(tmp_path):
    out = tmp_path / "f8.toml"
    res = new("formation", "--followers", "8", "--out", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "mu = 0.412: Lemma 9's bound 2 / lambda_max(L^II) = 0.5155, margin 0.1035" in res.stdout
    text = out.read_text()
    assert text.startswith("# A formation of 2 masters and 8 followers")
    assert "80% of Lemma 9's bound" in text
    sc = load_scenario(out)
    assert sc.followers == [f"f{k}" for k in range(1, 9)] and sc.masters == ["m1", "m2"]
    assert certificate(sc.name, game_checks(sc), static_only=True).passed
    # The chosen duration lets the followers settle: within 1 cm at the end, as flown.
    t, y = fly_formation(sc)
    summary, _ = formation_summary(sc, t, y)
    assert summary["settle_time_s"] is not None and summary["final_error_m"] < 0.01


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_a_new_coverage_passes_its_certificate_and_runs(tmp_path):
    out = tmp_path / "c16.toml"
    res = new("coverage", "--agents", "16", "--dims", "2", "--out", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    sc = load_scenario(out)
    assert len(sc.vehicles) == 16 and sc.coverage.dims == 2
    assert certificate(sc.name, game_checks(sc), static_only=True).passed
    small = tmp_path / "c4.toml"
    assert new("coverage", "--agents", "4", "--dims", "2", "--out", str(small)).returncode == 0
    res = subprocess.run([sys.executable, "-m", "feswarm", "run", "--no-plots",
                          str(small), "--duration",
                          "1", "--out", str(tmp_path / "run"), "--no-progress"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    s = read_summary(tmp_path / "run")
    assert s.evaluated and s.certificate.passed and s.rejected_messages == 0


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
@pytest.mark.parametrize("args,needle", [
    (["formation", "--followers", "30"], "`--followers`: 30 followers"),
    (["formation"], "`--followers`: give the number"),
    (["formation", "--followers", "3", "--agents", "3"], "`--agents`: coverage only"),
    (["coverage", "--agents", "1"], "`--agents`: give the number of agents"),
    (["coverage", "--agents", "4", "--region", "0,0,0,1,1"], "`--region`"),
])
def test_bad_requests_name_the_flag(tmp_path, args, needle):
    res = new(*args, "--out", str(tmp_path / "x.toml"))
    assert res.returncode == 2 and needle in res.stderr, res.stderr


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_an_existing_file_is_kept_unless_forced(tmp_path):
    out = tmp_path / "x.toml"
    out.write_text("mine")
    res = new("coverage", "--agents", "4", "--out", str(out))
    assert res.returncode == 2 and "--force" in res.stderr and out.read_text() == "mine"
    assert new("coverage", "--agents", "4", "--out", str(out), "--force").returncode == 0
    assert load_scenario(out).name == "coverage4"


def test_the_certificate_finds_vehicles_the_optimum_puts_closer_than_the_separation():
    """(4.6) against the safety layer's separation rule: the closest pair of vehicles at the
    optimum, masters included, along the masters' trajectories."""
    p = np.array([[[0, 0, 1], [1, 0, 1], [0.5, 0.5, 1]],
                  [[0, 0, 1], [0.25, 0, 1], [3, 3, 1]]], dtype=float)
    c = closest_pair(p, ["m1", "f1", "f2"], np.array([0.0, 0.5]), 0.3)
    assert not c.passed and c.value == pytest.approx(0.25)
    assert c.detail == "closest: m1 and f1 at t = 0.50 s"
    assert closest_pair(p[:1], ["m1", "f1", "f2"], np.array([0.0]), 0.3).passed


@pytest.mark.parametrize("n, region, fits", [(14, "-2,-2,0,2,2,2", 8), (9, "-2,-2,0,2,2,2", 8),
                                             (14, "-4,-2,0,4,2,2", None)])
def test_a_new_formation_whose_optimum_is_crowded_is_refused_naming_the_flag(
        tmp_path, n, region, fits):
    """`feswarm new formation --followers 14` wrote a formation whose neighbours sit 0.187 m
    apart at the optimum, under the 0.3 m separation: the plant's guard stopped them
    thousands of times and the error stayed at 2.09 m, while the certificate passed."""
    lo, hi = parse_region(region)
    text, _, _ = formation_text("crowded", n, lo, hi)
    sc = load_text(text, tmp_path / "crowded.toml")
    sep = next(c for c in game_checks(sc) if c.assumption == "(4.6), separation rule")
    if fits is None:  # twice the room: it fits, and nothing is refused
        assert sep.passed
        refuse_crowded(sc, n)
        return
    assert not sep.passed and not certificate(sc.name, game_checks(sc), static_only=True).passed
    with pytest.raises(ScenarioError, match=rf"`--followers {n}`: .* at most {fits} followers"):
        refuse_crowded(sc, n)
    assert list(tmp_path.iterdir()) == []  # nothing left where the file would go
