"""The rates-mode loop's delay margin (feswarm.control.delay_margin) and its certificate
checks (feswarm.control.assumptions.rates_checks, `feswarm check`): known answers, the
exact delayed discretization against an independent time-stepping of the same loop with a
delay line, properties over motor lags and periods, and the scenario's `[rates]` table."""

from __future__ import annotations

import ast
import math
import subprocess
import sys

import msgspec
import numpy as np
import pytest
from feswarm.bridge.rates import VELOCITY_TAU_S, filtered_velocity
from feswarm.plant.dynamics import cascade_rhs, hover_state
from hypothesis import given, settings
from hypothesis import strategies as st

from feswarm.control.assumptions import latency_limit_s, rates_checks
from feswarm.control.controllers import build_controllers
from feswarm.control.delay_margin import (
    BRIDGE_VELOCITY_TAU_S,
    FORMATION_SAFETY,
    RESOLUTION_S,
    SampledLaw,
    closed_loop_matrices,
    closed_loop_matrix,
    closed_loop_spectral_radius,
    controller_law,
    delay_margin_s,
    delayed_zoh,
    first_unstable_latency,
    formation_delay_margin_s,
    formation_loop,
    formation_matrix,
    ppgd_mode_gains,
    rates_loop,
    spectral_radius,
    vehicle_model,
)
from feswarm.control.lqr import LqrController
from feswarm.control.mpc import discretize
from feswarm.control.params import CRAZYFLIE_2
from feswarm.kernel.certificate import certificate
from feswarm.kernel.exits import ExitStatus
from feswarm.kernel.scenario import ScenarioError, load_scenario, resolve_scenario
from tests.conftest import ROOT

SEED_PATH = resolve_scenario("formation")
SEED = load_scenario(SEED_PATH)
T = 0.01  # the bridge's default pose period (--pose-hz 100)


def edit(tmp_path, old: str, new: str):
    text = SEED_PATH.read_text()
    assert old in text, old
    p = tmp_path / "s.toml"
    p.write_text(text.replace(old, new, 1))
    return p


def with_rates(tmp_path, body: str):
    return edit(tmp_path, "[plant.lqr]", f"[rates]\n{body}\n\n[plant.lqr]")


# -- the model: the plant's rate loop, the LQR's discrete closed loop, the MPC's law --------

def test_the_model_without_lag_is_the_plants_cascade_linearized_at_hover():
    """vehicle_model with no motor lag is the Jacobian of feswarm.plant's cascade (the
    nonlinear EoMs with its rate loop) at hover, by central differences."""
    p = CRAZYFLIE_2
    a, b = vehicle_model(p, motor_lag_s=0.0)
    x0 = hover_state(np.zeros((1, 3)))[0]
    u0 = np.array([p.hover_thrust_n, 0.0, 0.0, 0.0])

    def f(x, u):
        return cascade_rhs(x[None], u[:1], u[None, 1:], p, ideal_inner=False)[0]

    eps = 1e-6
    ja = np.column_stack([(f(x0 + eps * e, u0) - f(x0 - eps * e, u0)) / (2 * eps)
                          for e in np.eye(12)])
    jb = np.column_stack([(f(x0, u0 + eps * e) - f(x0, u0 - eps * e)) / (2 * eps)
                          for e in np.eye(4)])
    assert np.allclose(a, ja, atol=1e-6) and np.allclose(b, jb, atol=1e-6)


def test_zero_lag_and_zero_delay_give_the_lqrs_discrete_closed_loop():
    lqr = LqrController.from_weights(CRAZYFLIE_2, **msgspec.structs.asdict(SEED.plant.lqr))
    loop = rates_loop(SEED, controller="lqr", motor_lag_s=0.0, period_s=T, ideal_inner=True)
    ad, bd = discretize(loop.a, loop.b, T, "zoh")
    m = loop.matrix(0.0)
    x = slice(0, 9)
    assert np.allclose(m[x, x], ad - bd @ lqr.gain, atol=1e-12)
    assert np.allclose(m[:, 9:], 0.0)  # the one past-command slot is never read without delay
    assert spectral_radius(m) == pytest.approx(spectral_radius(ad - bd @ lqr.gain), abs=1e-12)


def test_a_short_period_without_delay_approaches_the_continuous_closed_loop():
    """With the rate loop and no delay, rho^(1/T) tends to e^(max Re eig(A + BFC)) as T -> 0."""
    f = controller_law(SEED, "lqr", period_s=T)
    a, b = vehicle_model(CRAZYFLIE_2, motor_lag_s=0.02)
    c = np.zeros((9, a.shape[0]))
    c[:, :9] = np.eye(9)
    slowest = float(np.max(np.linalg.eigvals(a + b @ f @ c).real))
    law = SampledLaw.static(f)
    rates = [math.log(spectral_radius(closed_loop_matrix(a, b, law, period_s=t, latency_s=0.0)))
             / t for t in (1e-2, 1e-3, 1e-4)]
    errors = [abs(r - slowest) for r in rates]
    assert errors[2] < errors[1] < errors[0] and errors[2] < 1e-3 * abs(slowest)


def test_a_whole_number_of_periods_is_the_textbook_shift_register():
    """latency = d T: x_{k+1} = Ad x_k + Bd u_{k-d}, built here directly."""
    f = controller_law(SEED, "lqr", period_s=T)
    a, b = vehicle_model(CRAZYFLIE_2, motor_lag_s=0.03)
    ad, bd = discretize(a, b, T, "zoh")
    n, d = a.shape[0], 3
    big = np.zeros((n + 4 * d, n + 4 * d))  # (x_k, u_{k-1}, .., u_{k-d})
    big[:n, :n] = ad
    big[:n, n + 4 * (d - 1):] = bd
    big[n:n + 4, :9] = f
    for j in range(1, d):
        big[n + 4 * j:n + 4 * (j + 1), n + 4 * (j - 1):n + 4 * j] = np.eye(4)
    want = np.sort_complex(np.linalg.eigvals(big))
    got = np.linalg.eigvals(closed_loop_matrix(a, b, SampledLaw.static(f), period_s=T,
                                               latency_s=d * T))
    got = np.sort_complex(got[np.abs(got) > 1e-9])  # the extra slot adds zero eigenvalues
    assert np.allclose(got, want[np.abs(want) > 1e-9], atol=1e-9)


def test_the_split_interval_is_continuous_across_whole_periods():
    """Just under 2T the held command u_{k-2} acts for (nearly) the whole period through
    Gamma_1; at 2T it does through Gamma_0: the same loop."""
    a, b = vehicle_model(CRAZYFLIE_2, motor_lag_s=0.03)
    full = discretize(a, b, T, "zoh")[1]
    _, g0, g1, d = delayed_zoh(a, b, period_s=T, latency_s=2 * T - 1e-10)
    _, h0, h1, e = delayed_zoh(a, b, period_s=T, latency_s=2 * T)
    assert (d, e) == (1, 2)
    assert np.allclose(g0, 0.0, atol=1e-6) and np.allclose(g1, full, atol=1e-6)  # O(1e-10 |B|)
    assert np.allclose(h0, full) and np.allclose(h1, 0.0)
    loop = rates_loop(SEED, controller="lqr", motor_lag_s=0.03, period_s=T)
    assert loop.spectral_radius(2 * T - 1e-10) == pytest.approx(loop.spectral_radius(2 * T),
                                                                abs=1e-7)


def test_the_mpcs_law_is_its_terminal_gain_k_j():
    """With the DARE's terminal cost, the condensed problem's unconstrained first input is the
    discrete LQR gain K_J (feswarm.control.mpc_condensed)."""
    sc = msgspec.structs.replace(SEED, plant=msgspec.structs.replace(SEED.plant,
                                                                      controller="mpc"))
    _, lqr, mpc = build_controllers(sc, CRAZYFLIE_2, T)
    assert np.allclose(controller_law(SEED, "mpc", period_s=T), mpc.design.k_term, atol=1e-9)
    assert np.allclose(controller_law(SEED, "lqr", period_s=T), -lqr.gain)


def test_the_velocity_filter_law_is_the_bridges_filter():
    """The certificate's velocity estimate (velocity_filter_law) against the bridge's own
    filtered_velocity, fed the same positions; the constants agree."""
    assert BRIDGE_VELOCITY_TAU_S == VELOCITY_TAU_S
    f = controller_law(SEED, "lqr", period_s=T)
    loop = rates_loop(SEED, controller="lqr", motor_lag_s=0.0, period_s=T,
                      velocity_tau_s=BRIDGE_VELOCITY_TAU_S)
    law = loop.law
    rng = np.random.default_rng(1)
    y = rng.normal(size=(40, 9))
    xi = np.concatenate([y[0, 0:3], np.zeros(3)])  # p_{-1} = p_0, v_hat_{-1} = 0
    v, p_prev = np.zeros(3), y[0, 0:3]
    for yk in y:
        u = law.cc @ xi + law.dc @ yk
        v = filtered_velocity(v, p_prev, T, yk[0:3])
        p_prev = yk[0:3]
        want = f @ np.concatenate([yk[0:3], v, yk[6:9]])
        assert np.allclose(u, want, atol=1e-12)
        xi = law.ac @ xi + law.bc @ yk


# -- the margin ----------------------------------------------------------------------------

@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
@pytest.mark.parametrize("controller", ["lqr", "mpc"])
def test_the_margin_falls_as_the_motor_lag_grows(controller):
    margins = [delay_margin_s(SEED, controller=controller, motor_lag_s=lag, period_s=T)
               for lag in (0.0, 0.01, 0.02, 0.03, 0.04, 0.05)]
    assert all(b < a for a, b in zip(margins, margins[1:])), margins
    assert margins[-1] > 0.0 and margins[0] < 0.2


@pytest.mark.parametrize("velocity_tau_s", [None, BRIDGE_VELOCITY_TAU_S])
@pytest.mark.parametrize("controller", ["lqr", "mpc"])
def test_the_spectral_radius_at_the_margin_is_one(controller, velocity_tau_s):
    kw = dict(controller=controller, motor_lag_s=0.03, period_s=T,
              velocity_tau_s=velocity_tau_s)
    m = delay_margin_s(SEED, **kw)
    below = closed_loop_spectral_radius(SEED, latency_s=m, **kw)
    above = closed_loop_spectral_radius(SEED, latency_s=m + RESOLUTION_S, **kw)
    assert below < 1.0 <= above
    assert below == pytest.approx(1.0, abs=1e-3) and above == pytest.approx(1.0, abs=1e-3)


def simulate_delayed_loop(controller, *, motor_lag_s, latency_s, velocity_tau_s, t_end_s,
                          sub=20):
    """Independent of the augmentation: the continuous model stepped exactly over fine steps
    h = T / sub, the controller sampled every T (the bridge's velocity filter itself, when
    asked), each command pushed into a delay line of latency / h steps and applied when it
    leaves. Returns the state norm at every sample."""
    f = controller_law(SEED, controller, period_s=T)
    a, b = vehicle_model(CRAZYFLIE_2, motor_lag_s=motor_lag_s)
    h = T / sub
    ah, bh = discretize(a, b, h, "zoh")
    steps = round(latency_s / h)
    assert abs(steps * h - latency_s) < 1e-12, "the latency must be whole fine steps"
    x = 0.01 * np.random.default_rng(7).normal(size=a.shape[0])  # every mode excited
    line = [np.zeros(4)] * steps
    v, p_prev = np.zeros(3), x[0:3].copy()
    u = np.zeros(4)
    norms = []
    for i in range(round(t_end_s / h)):
        if i % sub == 0:
            y = x[:9].copy()
            if velocity_tau_s is not None:
                v = filtered_velocity(v, p_prev, T, y[0:3])
                p_prev = y[0:3].copy()
                y[3:6] = v
            u = f @ y
            norms.append(float(np.linalg.norm(x[:9])))
        line.append(u)
        x = ah @ x + bh @ line.pop(0)
    return np.array(norms)


@pytest.mark.parametrize("velocity_tau_s", [None, BRIDGE_VELOCITY_TAU_S])
@pytest.mark.parametrize("lag", [0.03, 0.05])
def test_the_delayed_loop_flown_step_by_step_is_stable_under_the_margin_and_grows_over(
        lag, velocity_tau_s):
    h = T / 20
    m = delay_margin_s(SEED, controller="lqr", motor_lag_s=lag, period_s=T,
                       velocity_tau_s=velocity_tau_s)
    for factor, stable in ((0.85, True), (1.15, False)):
        latency = round(factor * m / h) * h
        norms = simulate_delayed_loop("lqr", motor_lag_s=lag, latency_s=latency,
                                      velocity_tau_s=velocity_tau_s, t_end_s=20.0)
        if stable:
            assert norms[-100:].max() < 0.05 * norms[0], (latency, norms[-1])
        else:
            assert norms[-100:].max() > 20 * norms[0], (latency, norms[-1])
        # The envelope's growth per sample over the last 10 s is the spectral radius.
        rho = closed_loop_spectral_radius(SEED, controller="lqr", motor_lag_s=lag,
                                          latency_s=latency, period_s=T,
                                          velocity_tau_s=velocity_tau_s)
        early, late = norms[-1000:-900].max(), norms[-100:].max()
        assert (late / early) ** (1 / 900) == pytest.approx(rho, abs=5e-4)


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
@settings(max_examples=30, deadline=None)
@given(lag=st.floats(0.0, 0.06), period=st.floats(0.004, 0.02),
       controller=st.sampled_from(["lqr", "mpc"]),
       velocity_tau_s=st.sampled_from([None, BRIDGE_VELOCITY_TAU_S]))
def test_the_margin_is_the_first_crossing_over_lags_and_periods(lag, period, controller,
                                                                 velocity_tau_s):
    loop = rates_loop(SEED, controller=controller, motor_lag_s=lag, period_s=period,
                      velocity_tau_s=velocity_tau_s)
    m = first_unstable_latency(loop)
    if m == 0.0:
        assert loop.spectral_radius(0.0) >= 1.0
        return
    assert math.isfinite(m) and m < 0.2
    assert loop.spectral_radius(m) < 1.0 <= loop.spectral_radius(m + RESOLUTION_S)
    # No instability below it, on a grid of its own (not the scan's).
    grid = np.linspace(0.0, m, 37, endpoint=False)
    assert max(loop.spectral_radius(float(t)) for t in grid) < 1.0


@pytest.mark.parametrize("module", ["delay_margin", "sampled_loop", "vehicle_margin",
                                    "formation_margin"])
def test_the_module_is_pure(module):
    tree = ast.parse((ROOT / f"feswarm/control/{module}.py").read_text())
    roots = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
             for a in n.names}
    roots |= {n.module.split(".")[0] for n in ast.walk(tree)
              if isinstance(n, ast.ImportFrom) and n.module}
    assert not roots & {"zenoh", "cflib", "time", "threading", "socket", "subprocess"}
    assert not {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                and n.module and n.module.startswith(("feswarm.bridge", "feswarm.plant"))}


# -- the scenario's [rates] table and the certificate --------------------------------------

def test_rates_table_defaults_and_errors_name_the_field(tmp_path):
    assert (SEED.rates.motor_lag_s, SEED.rates.latency_s) == (0.03, 0.02)
    sc = load_scenario(with_rates(tmp_path, "motor_lag_s = 0.05\nlatency_s = 0.01"))
    assert (sc.rates.motor_lag_s, sc.rates.latency_s) == (0.05, 0.01)
    with pytest.raises(ScenarioError, match=r"\$\.rates\.motor_lag_s"):
        load_scenario(with_rates(tmp_path, "motor_lag_s = -0.01"))
    with pytest.raises(ScenarioError, match=r"\$\.rates\.latency_s"):
        load_scenario(with_rates(tmp_path, 'latency_s = "20 ms"'))
    with pytest.raises(ScenarioError, match=r"unknown field `latency`.*\$\.rates"):
        load_scenario(with_rates(tmp_path, "latency = 0.02"))


def formation_margin(sc=SEED, lag=0.03):
    return formation_delay_margin_s(sc, controller=sc.controller_of(sc.vehicles[0]),
                                    motor_lag_s=lag, period_s=T)


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
def test_the_seed_formation_at_20_ms_passes_the_vehicles_checks_and_fails_the_formations():
    """The seed's verdict (issue 23 item 2): at its declared 20 ms and 30 ms of motor lag
    each vehicle keeps more than twice the latency (42.9 ms of margin), but PPGD's loop
    through the vehicles has 28.7 ms, and 20 ms is more than half of it: rates mode is
    refused for it, and the bridge's in-flight limit is the formation's half."""
    checks = rates_checks(SEED)
    cert = certificate(SEED.name, checks, static_only=True)
    assert not cert.passed
    vehicle = [c for c in checks if c.assumption.startswith(("Lemma 5", "delay margin"))]
    formation = [c for c in checks if c.assumption == "Lemma 9, delay margin"]
    assert all(c.part == "rates" for c in checks) and len(vehicle) == 3 and len(formation) == 2
    (stable,) = [c for c in vehicle if c.relation == "<"]
    (half,) = [c for c in vehicle if c.relation == "<="]
    assert stable.passed and half.passed and stable.value < 1.0
    # The certificate's loop is the one the bridge flies: behind its velocity filter.
    m = delay_margin_s(SEED, controller="lqr", motor_lag_s=0.03, period_s=T,
                       velocity_tau_s=BRIDGE_VELOCITY_TAU_S)
    assert half.value == 0.02 and half.limit == pytest.approx(m / 2)
    (info,) = [c for c in vehicle if c.relation == "info"]
    assert info.value == pytest.approx(delay_margin_s(
        SEED, controller="lqr", motor_lag_s=0.03, period_s=T))
    (f_stable,) = [c for c in formation if c.relation == "<"]
    (f_half,) = [c for c in formation if c.relation == "<="]
    fm = formation_margin()
    assert 0.027 < fm < 0.030 and fm < 0.7 * m
    assert f_stable.passed and 0.99 < f_stable.value < 1.0  # stable at 20 ms, but
    assert f_half.passed is False and f_half.limit == pytest.approx(FORMATION_SAFETY * fm)
    assert f_half.margin == pytest.approx(FORMATION_SAFETY * fm - 0.02)
    assert "-0.707" in f_half.detail
    assert [c.assumption for c in cert.failures] == ["Lemma 9, delay margin"]
    assert latency_limit_s(SEED, T) == pytest.approx(FORMATION_SAFETY * fm)


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
def test_a_step_size_with_no_negative_mode_keeps_the_vehicles_margin(tmp_path):
    """mu <= 1 / lambda_max(L^II) (0.293 on the seed's path) leaves PPGD no mode of
    negative gain: at mu = 0.29 the height keeps the vehicle's whole margin, the horizontal
    loop through the mode of +0.83 limits at 41.1 ms (1.8 ms under the vehicle's), and the
    seed's 20 ms passes (limit 20.6 ms); mu = 0.35 still has a mode of -0.195: 38.8 ms."""
    sc = load_scenario(edit(tmp_path, "mu = 0.5 ", "mu = 0.29 "))
    assert ppgd_mode_gains(sc).min() > 0
    m = delay_margin_s(sc, controller="lqr", motor_lag_s=0.03, period_s=T,
                       velocity_tau_s=BRIDGE_VELOCITY_TAU_S)
    assert formation_delay_margin_s(sc, controller="lqr", motor_lag_s=0.03, period_s=T,
                                    axes=(2,)) == pytest.approx(m, abs=2 * RESOLUTION_S)
    fm = formation_margin(sc)
    assert m - 0.003 < fm < m and FORMATION_SAFETY * fm > 0.02
    assert certificate(sc.name, rates_checks(sc), static_only=True).passed
    assert latency_limit_s(sc, T) == pytest.approx(FORMATION_SAFETY * fm)
    sc = load_scenario(edit(tmp_path, "mu = 0.5 ", "mu = 0.35 "))
    assert formation_margin(sc) < m - 0.002
    assert not certificate(sc.name, rates_checks(sc), static_only=True).passed


@pytest.mark.multiprocess  # starts a process (tests/conftest.py)
def test_a_latency_over_half_the_margin_fails_and_feswarm_check_refuses_it(tmp_path):
    fm = formation_margin()
    vehicle_half = delay_margin_s(SEED, controller="lqr", motor_lag_s=0.03, period_s=T,
                                  velocity_tau_s=BRIDGE_VELOCITY_TAU_S) / 2
    limit = latency_limit_s(SEED, T)
    assert limit == pytest.approx(FORMATION_SAFETY * fm) and limit < vehicle_half
    # Over the formation's limit, under the vehicle's: the formation's check alone fails.
    mid = with_rates(tmp_path, f"latency_s = {limit + 0.002:.4f}")
    fails = [c for c in rates_checks(load_scenario(mid)) if c.passed is False]
    assert [c.assumption for c in fails] == ["Lemma 9, delay margin"]
    assert fails[0].margin == pytest.approx(-0.002, abs=1e-4)
    # Over both.
    bad = with_rates(tmp_path, f"latency_s = {vehicle_half + 0.002:.4f}")
    fails = [c for c in rates_checks(load_scenario(bad)) if c.passed is False]
    assert sorted(c.assumption for c in fails) == ["Lemma 9, delay margin", "delay margin"]
    res = subprocess.run([sys.executable, "-m", "feswarm", "check", str(bad), "--static",
                          "--rates"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == ExitStatus.CERTIFICATE, res.stdout + res.stderr
    assert "FAIL  delay margin" in res.stdout and "rates.latency_s" in res.stdout
    assert "lag  30 ms" in res.stdout  # the table
    # The seed as it is: refused for rates mode, by the formation's margin only; without
    # --rates that is said with its own verdict, and the simulated plant's certificate passes.
    res = subprocess.run([sys.executable, "-m", "feswarm", "check", "formation", "--static"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == ExitStatus.SUCCESS, res.stdout + res.stderr
    assert "rates mode (`feswarm bridge --mode rates`): REFUSED" in res.stdout
    assert "a smaller `planner.mu`" in res.stdout
    res = subprocess.run([sys.executable, "-m", "feswarm", "check", "formation", "--static",
                          "--rates"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == ExitStatus.CERTIFICATE, res.stdout + res.stderr
    assert "FAIL  Lemma 9, delay margin" in res.stdout
    assert "FAIL  delay margin" not in res.stdout
    table = res.stdout.split("pre-flight certificate")[0]
    row = next(line for line in table.splitlines() if line.split()[:1] == ["LQR"])
    want = [delay_margin_s(SEED, controller="lqr", motor_lag_s=lag, period_s=T) * 1e3
            for lag in (0.02, 0.03, 0.05)]
    assert [float(x) for x in row.split()[1:]] == pytest.approx(want, abs=0.05)
    row = next(line for line in table.splitlines() if line.split()[:2] == ["formation", "LQR"])
    want = [formation_margin(lag=lag) * 1e3 for lag in (0.02, 0.03, 0.05)]
    assert [float(x) for x in row.split()[2:]] == pytest.approx(want, abs=0.05)
    # Just under the formation's limit: accepted.
    ok = with_rates(tmp_path, f"latency_s = {limit - 0.0005:.4f}")
    res = subprocess.run([sys.executable, "-m", "feswarm", "check", str(ok), "--static",
                          "--rates"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == ExitStatus.SUCCESS, res.stdout + res.stderr


def test_coverage_says_its_planners_loop_is_not_certified():
    sc = load_scenario(resolve_scenario("coverage"))
    checks = rates_checks(sc)
    (info,) = [c for c in checks if "not certified" in c.what]
    assert info.relation == "info" and info.part == "rates" and "Lloyd" in info.what
    assert not [c for c in checks if c.assumption == "Lemma 9, delay margin"]
    assert latency_limit_s(sc, T) == pytest.approx(delay_margin_s(
        sc, controller="lqr", motor_lag_s=sc.rates.motor_lag_s, period_s=T,
        velocity_tau_s=BRIDGE_VELOCITY_TAU_S) / 2)


def test_a_loop_unstable_without_delay_has_no_margin_and_fails(tmp_path):
    """A 5 Hz pose rate cannot fly the seed's LQR at all: margin 0, both checks fail."""
    loop = rates_loop(SEED, controller="lqr", motor_lag_s=0.03, period_s=0.2)
    assert loop.spectral_radius(0.0) > 1.0 and first_unstable_latency(loop) == 0.0
    checks = rates_checks(SEED, 0.2)
    assert {c.assumption for c in checks if c.passed is False} == {
        "Lemma 5, Assumption 4", "delay margin", "Lemma 9, delay margin"}


def test_the_mpcs_checks_when_the_scenario_flies_it(tmp_path):
    sc = load_scenario(edit(tmp_path, 'controller = "lqr"', 'controller = "mpc"'))
    checks = rates_checks(sc)
    assert all("MPC" in c.what for c in checks) and len(checks) == 5
    assert latency_limit_s(sc, T) == pytest.approx(min(
        delay_margin_s(sc, controller="mpc", motor_lag_s=0.03, period_s=T,
                       velocity_tau_s=BRIDGE_VELOCITY_TAU_S) / 2,
        FORMATION_SAFETY * formation_delay_margin_s(sc, controller="mpc", motor_lag_s=0.03,
                                                    period_s=T)))


def test_bad_inputs_are_value_errors_naming_them():
    a, b = vehicle_model(CRAZYFLIE_2, motor_lag_s=0.0)
    with pytest.raises(ValueError, match="latency_s"):
        delayed_zoh(a, b, period_s=T, latency_s=-1e-3)
    with pytest.raises(ValueError, match="period_s"):
        delayed_zoh(a, b, period_s=0.0, latency_s=0.0)
    with pytest.raises(ValueError, match="motor_lag_s"):
        vehicle_model(CRAZYFLIE_2, motor_lag_s=math.nan)


@pytest.mark.slow  # long for the inner loop: make test runs it, make check not
@pytest.mark.parametrize("backend", ["plant", "firmware"])
def test_the_vehicle_flown_with_the_bridges_chain_agrees_with_the_margin(backend):
    """bench/bench_latency.py's flight: the bridge's RatesPilot on its velocity filter after
    a 0.1 m step, flying feswarm.plant's nonlinear vehicle with a motor lag, or the firmware
    stand-in (tests/firmware: its rate PID, mixer, compensation, lagged motors). At 0.85x
    the predicted margin (the bridge's filter modelled) the hold decays and settles; at
    1.15x it does not."""
    sys.path.insert(0, str(ROOT / "bench"))
    import bench_latency

    m = delay_margin_s(SEED, controller="lqr", motor_lag_s=0.03, period_s=T,
                       velocity_tau_s=BRIDGE_VELOCITY_TAU_S)
    kw = dict(backend=backend, controller="lqr", motor_lag_s=0.03, period_s=T,
              physics_hz=1000.0, t_end_s=7.0, window_s=2.0)
    under = bench_latency.fly(SEED, latency_s=0.85 * m, **kw)
    over = bench_latency.fly(SEED, latency_s=1.15 * m, **kw)
    assert under.stable and under.settled and under.final_m < 1e-3, under
    assert not over.stable and (over.diverged or over.p2p_m > 5e-3), over


# -- the formation's loop: PPGD closed through the vehicles ---------------------------------

def simulate_formation(*, motor_lag_s, latency_s, planner_delay_ticks=1, t_end_s=20.0,
                       sub=20, axes=(0, 1, 2), sc=SEED):
    """Independent of formation_matrix and of the modes: the seed's three followers, each
    the continuous model stepped exactly over h = T / sub with its own delay line of
    latency / h steps, its LQR sampled every T behind the bridge's own filtered_velocity,
    and Algorithm 1 itself (ppgd_step_floats, with a region and a step bound nu out of reach:
    the small-signal loop the margin is of) on the measured positions of
    ``planner_delay_ticks`` samples ago, the masters held at their hover points (the
    loop's input, zero here). Deviations from hover: the followers hover about the
    formation's optimum, all at the origin of their own coordinates, so the gradient sees
    the deviations only. Returns the followers' position-deviation norm at every sample."""
    from feswarm.agents.formation import ppgd_step_floats

    f = controller_law(sc, "lqr", period_s=T)
    a, b = vehicle_model(CRAZYFLIE_2, motor_lag_s=motor_lag_s)
    h = T / sub
    ah, bh = discretize(a, b, h, "zoh")
    steps = round(latency_s / h)
    assert abs(steps * h - latency_s) < 1e-12, "the latency must be whole fine steps"
    followers = sc.followers
    nbrs = {i: sc.neighbours(i) for i in followers}
    rng = np.random.default_rng(11)
    x = {i: 1e-3 * rng.normal(size=a.shape[0]) for i in followers}  # every mode excited
    lines = {i: [np.zeros(4)] * steps for i in followers}
    v = {i: np.zeros(3) for i in followers}
    prev = {i: x[i][0:3].copy() for i in followers}
    sp = {i: np.zeros(3) for i in followers}
    u = {i: np.zeros(4) for i in followers}
    history = []  # measured positions per sample, masters at 0
    big = (-1e12,) * 3, (1e12,) * 3  # the region and the step bound never active
    norms = []
    for k in range(round(t_end_s / h)):
        if k % sub == 0:
            pos = {i: x[i][0:3].copy() for i in followers}
            history.append(pos)
            src = history[-1 - planner_delay_ticks] if len(history) > planner_delay_ticks \
                else None
            for i in followers:
                if src is not None:
                    y = [tuple(src[j]) if j in src else (0.0, 0.0, 0.0) for j in nbrs[i]]
                    step = ppgd_step_floats(tuple(src[i]), y, mu=sc.planner.mu, nu=1e12,
                                            lo=big[0], hi=big[1])
                    sp[i] = np.zeros(3)
                    sp[i][list(axes)] = np.array(step)[list(axes)]
                v[i] = filtered_velocity(v[i], prev[i], T, pos[i])
                prev[i] = pos[i]
                y9 = x[i][:9].copy()
                y9[3:6] = v[i]
                y9[0:3] -= sp[i]  # the law acts on p - s; the filter saw p
                u[i] = f @ y9
            norms.append(float(np.sqrt(sum(np.sum(pos[i] ** 2) for i in followers))))
        for i in followers:
            lines[i].append(u[i])
            x[i] = ah @ x[i] + bh @ lines[i].pop(0)
    return np.array(norms)


def test_ppgds_modes_are_one_minus_mu_times_l_iis_spectrum():
    assert SEED.followers == ["f1", "f2", "f3"] and SEED.planner.mu == 0.5
    # The path m1 - f1 - f2 - f3 - m2: L^II = tridiag(-1, 2, -1), eigenvalues 2 - sqrt 2, 2,
    # 2 + sqrt 2.
    r = 1 / math.sqrt(2)
    assert np.allclose(ppgd_mode_gains(SEED), [-r, 0.0, r], atol=1e-12)


def test_the_formations_loop_without_feedback_is_the_vehicles():
    """A mode of gain 0 is the single vehicle's loop (the planner's register only adds
    zero eigenvalues): the formation's margin is never above a gain-0 mode's."""
    loop = rates_loop(SEED, controller="lqr", motor_lag_s=0.03, period_s=T,
                      velocity_tau_s=BRIDGE_VELOCITY_TAU_S)
    for lat in (0.0, 0.013, 0.031):
        for dp in (0, 1, 2):
            assert spectral_radius(formation_matrix(loop, lat, 0.0, planner_delay_ticks=dp)) \
                == pytest.approx(loop.spectral_radius(lat), abs=1e-9)
    assert formation_delay_margin_s(SEED, controller="lqr", motor_lag_s=0.03, period_s=T) \
        <= delay_margin_s(SEED, controller="lqr", motor_lag_s=0.03, period_s=T,
                          velocity_tau_s=BRIDGE_VELOCITY_TAU_S)


def test_the_setpoint_input_is_the_laws_error_on_position():
    """A constant setpoint s moves the sampled loop's equilibrium to p = s: the DC gain
    from s to the position, through the closed_loop_matrices' input W Ds, is the identity
    (with and without the velocity filter, at a delay)."""
    for tau in (None, BRIDGE_VELOCITY_TAU_S):
        loop = rates_loop(SEED, controller="lqr", motor_lag_s=0.03, period_s=T,
                          velocity_tau_s=tau)
        m, w = closed_loop_matrices(loop.a, loop.b, loop.law, period_s=T, latency_s=0.017)
        dc = np.linalg.solve(np.eye(m.shape[0]) - m, w @ loop.law.ds)
        assert np.allclose(dc[0:3], np.eye(3), atol=1e-9)


@pytest.mark.parametrize("lag,dp", [(0.03, 1), (0.05, 1), (0.03, 2)])
def test_the_formation_flown_step_by_step_is_stable_under_its_margin_and_grows_over(lag, dp):
    """simulate_formation (Algorithm 1 itself, per vehicle, no modes) against the
    formation's margin: decaying at 0.85x, growing at 1.15x, at the worst mode's radius."""
    h = T / 20
    fl = formation_loop(SEED, controller="lqr", motor_lag_s=lag, period_s=T,
                        planner_delay_ticks=dp)
    m = first_unstable_latency(fl)
    assert m < 0.85 * delay_margin_s(SEED, controller="lqr", motor_lag_s=lag, period_s=T,
                                     velocity_tau_s=BRIDGE_VELOCITY_TAU_S)
    for factor, stable in ((0.85, True), (1.15, False)):
        latency = round(factor * m / h) * h
        norms = simulate_formation(motor_lag_s=lag, latency_s=latency, planner_delay_ticks=dp)
        if stable:
            assert norms[-100:].max() < 0.05 * norms[0], (latency, norms[-1])
        else:
            assert norms[-100:].max() > 20 * norms[0], (latency, norms[-1])
        early, late = norms[-1000:-900].max(), norms[-100:].max()
        assert (late / early) ** (1 / 900) == pytest.approx(fl.spectral_radius(latency),
                                                            abs=5e-4)


def test_the_formations_critical_loop_is_the_height():
    """At 30 ms of lag behind the bridge's filter, PPGD's -0.707 mode on z sets the margin;
    the horizontal loop (through the attitude) keeps more. The flight agrees: z alone fed
    back grows over the margin, x and y alone do not."""
    kw = dict(controller="lqr", motor_lag_s=0.03, period_s=T)
    full = formation_delay_margin_s(SEED, **kw)
    z = formation_delay_margin_s(SEED, axes=(2,), **kw)
    xy = formation_delay_margin_s(SEED, axes=(0, 1), **kw)
    assert z == full and xy > full + 0.005
    fl = formation_loop(SEED, **kw)
    radii = fl.mode_radii(full + 2 * RESOLUTION_S)
    assert fl.gains[int(np.argmax(radii))] == pytest.approx(-1 / math.sqrt(2))
    h = T / 20
    latency = round(1.15 * full / h) * h
    assert latency < xy
    grow = simulate_formation(motor_lag_s=0.03, latency_s=latency, axes=(2,), t_end_s=10.0)
    flat = simulate_formation(motor_lag_s=0.03, latency_s=latency, axes=(0, 1), t_end_s=10.0)
    assert grow[-1] > 5 * grow[0] and flat[-1] < 0.2 * flat[0]


def test_a_coverage_scenario_has_no_formation_loop():
    with pytest.raises(ScenarioError, match="kind"):
        formation_loop(load_scenario(resolve_scenario("coverage")), controller="lqr",
                       motor_lag_s=0.03, period_s=T)
    with pytest.raises(ValueError, match="planner_delay_ticks"):
        formation_matrix(rates_loop(SEED, controller="lqr", motor_lag_s=0.03, period_s=T),
                         0.01, 0.5, planner_delay_ticks=-1)


def test_the_formation_flown_on_the_firmware_stand_in_agrees_with_its_margin():
    """bench/bench_formation_latency.py's flight: the seed formation on the firmware
    stand-in (tests/hil_crazyflie.World stepped in process), the bridge's RatesPilot, PPGD
    per pose on poses a tick old, 30 ms of motor lag. Under the formation's margin (and far
    under the vehicle's) at 0.85x the critical mode has decayed; at 1.15x (still under the
    vehicle's margin, 0.77x of it) it has grown into a limit cycle of centimetres."""
    sys.path.insert(0, str(ROOT / "bench"))
    import bench_formation_latency as bench

    fm = formation_margin()
    vm = delay_margin_s(SEED, controller="lqr", motor_lag_s=0.03, period_s=T,
                        velocity_tau_s=BRIDGE_VELOCITY_TAU_S)
    grid = lambda x: 2e-3 * round(x / 2e-3)  # noqa: E731 - the stand-in's 2 ms
    under, over = grid(0.85 * fm), grid(1.15 * fm)
    assert over < 0.8 * vm
    kw = dict(motor_lag_s=0.03, duration_s=20.0, window_s=3.0, noise_m=0.0)  # masters stop: 12.5 s
    a = bench.fly(SEED, latency_s=under, **kw)
    b = bench.fly(SEED, latency_s=over, **kw)
    assert not a.lost and not a.unstable(3e-4) and a.mode_p2p_m < 3e-4, a
    assert a.final_error_m < 1e-3, a
    assert b.unstable(3e-4) and (b.lost or b.mode_p2p_m > 0.01), b
