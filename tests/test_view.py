"""`feswarm view`: the live page. Its snapshot (feswarm.monitor.view_state) by unit tests;
the page in a real headless Chromium (Debian's, driven by Playwright) on a running formation
and coverage; and the view's load on a run: none on the agents' message counts."""

from __future__ import annotations

import ast
import json
import os
import shutil
import signal
import time
import urllib.request

import numpy as np
import pytest

from feswarm.kernel import wire
from feswarm.kernel.counters import HostCounters
from feswarm.kernel.demand import density_at
from feswarm.kernel.scenario import load_scenario, resolve_scenario, with_overrides
from feswarm.math.graph import laplacian_blocks
from feswarm.math.optimum import optimal_formation
from feswarm.monitor import scene, view_labels, view_pace, view_state
from feswarm.monitor.coverage_eval import centroids_and_cost, coverage_space
from feswarm.monitor.view_state import Latest, extend_series, snapshot
from tests.conftest import ROOT, Swarm, client_session, finish
from tests.stand_in_agents import StandInAgents

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


def scenario(name: str, dims: int | None = None):
    sc = load_scenario(resolve_scenario(name))
    return with_overrides(sc, dims=dims) if dims else sc


def frame(sc, y, t=1.0, tick=200, leave_out=()):
    poses = [wire.VehiclePose(v, tuple(p)) for v, p in zip(sc.ids, y) if v not in leave_out]
    return wire.Poses(sender="plant", seq=tick, t=t, tick=tick, poses=poses)


def spread(sc, seed=0):
    """Vehicles at random points inside the region (V, 3)."""
    lo, hi = np.array(sc.region.lo), np.array(sc.region.hi)
    return np.random.default_rng(seed).uniform(lo + 0.2, hi - 0.2, (len(sc.ids), 3))


def test_view_state_is_functional_core():
    tree = ast.parse((ROOT / "feswarm/monitor/view_state.py").read_text())
    roots = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
             for a in n.names}
    roots |= {n.module.split(".")[0] for n in ast.walk(tree)
              if isinstance(n, ast.ImportFrom) and n.module}
    assert not roots & {"zenoh", "time", "threading", "socket", "http", "subprocess"}


def test_a_formation_snapshot_has_every_vehicle_its_graph_and_the_recorders_errors():
    sc = scenario("formation")
    y = spread(sc)
    sp = {"f1": (0.1, 0.2, 1.0)}
    view, past = snapshot(sc, Latest(frame=frame(sc, y), setpoints=sp), None, {"frames_in": 3})
    json.dumps(view, allow_nan=False)  # what the page gets
    assert [v["id"] for v in view["vehicles"]] == sc.ids
    assert {v["role"] for v in view["vehicles"]} == {"master", "follower"}
    np.testing.assert_allclose([v["pos"] for v in view["vehicles"]], y, atol=1e-4)
    assert view["graph"] == [list(e) for e in sc.graph.edges] and len(view["graph"]) == 4
    assert view["cells"] == [] and view["demand"] == {}
    want = scene.errors(sc, y, None)
    assert set(view["errors"]) == set(sc.followers) == set(want)
    for f in want:
        assert view["errors"][f] == pytest.approx(want[f], rel=1e-3)
    assert view["max_error"] == pytest.approx(max(want.values()), rel=1e-3)
    assert past.series == ((1.0, max(want.values())),) and view["series"][0][0] == 1.0
    assert next(v for v in view["vehicles"] if v["id"] == "f1")["setpoint"] == [0.1, 0.2, 1.0]
    assert view["run"]["progress"] == pytest.approx(1.0 / sc.duration_s, abs=1e-4)
    assert view["counters"] == {"frames_in": 3}


@pytest.mark.parametrize("dims", [2, 3])
def test_a_coverage_snapshot_has_its_cells_demand_and_centroid_gaps(dims):
    sc = scenario("coverage", dims)
    y = spread(sc, seed=dims)
    if dims == 2:
        y[:, 2] = sc.coverage.altitude_m
    rho = density_at(sc.density, 3.0, dims)
    view, _ = snapshot(sc, Latest(frame=frame(sc, y), rho=rho))
    json.dumps(view, allow_nan=False)
    assert len(view["vehicles"]) == 4 and view["graph"] == []
    assert [c["uav"] for c in view["cells"]] == sc.ids
    want = scene.errors(sc, y, rho)
    assert set(view["errors"]) == set(sc.ids)
    for v in sc.ids:
        assert view["errors"][v] == pytest.approx(want[v], rel=1e-3)
    if dims == 2:  # the cells partition the plane, each holds its vehicle
        from matplotlib.path import Path
        area = 0.0
        for c, p in zip(view["cells"], y):
            assert c["side"] is None
            poly = np.array(c["top"])
            assert Path(poly).contains_point(p[:2])
            x, yy = poly[:, 0], poly[:, 1]
            area += 0.5 * abs(np.dot(x, np.roll(yy, 1)) - np.dot(yy, np.roll(x, 1)))
        assert area == pytest.approx(16.0, rel=1e-3)  # the 4 m x 4 m region
        assert set(view["demand"]) == {"top"} and view["cuts"] == {}
    else:  # cut by the planes through the agents' median height and median y
        assert view["cuts"] == pytest.approx({"top": np.median(y[:, 2]),
                                              "side": np.median(y[:, 1])}, abs=1e-4)
        assert all(c["top"] or c["side"] for c in view["cells"])
        assert set(view["demand"]) == {"top", "side"}
    top = view["demand"]["top"]
    assert len(top["grid"]) == top["n"] ** 2 and max(top["grid"]) == 99
    assert len(top["ellipses"]) == len(rho.weights)


def test_a_partial_frame_shows_who_is_there_and_no_error():
    sc = scenario("formation")
    view, past = snapshot(sc, Latest(frame=frame(sc, spread(sc), leave_out=("f2",))))
    assert [v["pos"] is None for v in view["vehicles"]] == [v == "f2" for v in sc.ids]
    assert view["errors"] == {} and view["max_error"] is None and past.series == ()
    assert view["worst"] is None and all(v["target"] is None for v in view["vehicles"])
    empty, _ = snapshot(sc, Latest())
    assert empty["run"]["tick"] is None and all(v["pos"] is None for v in empty["vehicles"])


def test_safety_modes_events_and_a_foreign_scenario_are_shown():
    sc = scenario("formation")
    st = wire.UavStatus(sender="plant", seq=1, t=2.5, mode=wire.Mode.HOLD,
                        reason="no setpoint <script>", cause=wire.Cause.LEASE_HOLD)
    run = wire.RunState(sender="plant", seq=0, t=2.5, phase="running", duration=25.0,
                        clock="lockstep", digest="abcdef")
    latest = Latest(frame=frame(sc, spread(sc), t=2.5), modes={"f3": st},
                    events=(view_state.event("f3", st),), run=run)
    view, _ = snapshot(sc, latest, digest="abcdef")
    assert next(v for v in view["vehicles"] if v["id"] == "f3")["mode"] == "hold"
    assert view["modes"] == {"fly": 4, "hold": 1}
    assert view["events"] == [{"t": 2.5, "uav": "f3", "mode": "hold", "cause": "lease_hold",
                               "reason": "no setpoint <script>"}]
    assert view["run"]["phase"] == "running" and view["run"]["digest_ok"]
    assert not snapshot(sc, latest, digest="123456")[0]["run"]["digest_ok"]


def test_the_error_series_grows_restarts_and_thins():
    s = extend_series((), 0.0, 1.0)
    s = extend_series(s, 0.1, 0.5)
    assert extend_series(s, 0.1, 0.4) == s  # the same frame again
    assert extend_series(s, 0.2, None) == s  # no error (a partial frame)
    assert extend_series(s, 0.05, 2.0) == ((0.05, 2.0),)  # a new run on the same keys
    long = ()
    for k in range(1000):
        long = extend_series(long, k * 0.01, 1.0 / (k + 1), limit=100)
    assert len(long) <= 100 and long[0][0] == 0.0 and long[-1][0] == pytest.approx(9.99)
    assert [t for t, _ in long] == sorted(t for t, _ in long)


def test_an_ellipse_is_two_standard_deviations_along_its_axes():
    e = view_state.ellipse(np.array([1.0, 2.0]), np.array([[4.0, 0.0], [0.0, 1.0]]))
    assert e["c"] == [1.0, 2.0] and e["r"] == [4.0, 2.0] and abs(e["deg"]) % 180 == 0
    rot = view_state.ellipse(np.zeros(2), np.array([[2.5, 1.5], [1.5, 2.5]]))  # axes at 45 deg
    assert rot["r"] == pytest.approx([4.0, 2.0]) and rot["deg"] % 180 == pytest.approx(45.0)


def test_the_targets_are_the_optimum_and_the_centroids_and_the_worst_is_named():
    """A follower's target is the optimum (4.6) of the masters' measured positions, a coverage
    agent's its cell's centroid; the error is the distance to it (the recorder's measure), the
    ranking puts the largest first, and a follower put on its target has no error."""
    sc = scenario("formation")
    y = spread(sc, seed=4)
    view, _ = snapshot(sc, Latest(frame=frame(sc, y)))
    l_ii, l_mi = laplacian_blocks(sc.followers, sc.masters, sc.graph.edges)
    h = optimal_formation(l_ii, l_mi, y[[sc.ids.index(m) for m in sc.masters]])
    got = {v["id"]: v["target"] for v in view["vehicles"]}
    for n, f in enumerate(sc.followers):
        np.testing.assert_allclose(got[f], h[n], atol=1e-4)
    assert all(got[m] is None for m in sc.masters)
    want = scene.errors(sc, y, None)
    assert view["ranking"] == sorted(want, key=lambda v: -want[v])
    assert view["worst"] == max(want, key=want.get) == view["ranking"][0]
    on = y.copy()
    on[[sc.ids.index(f) for f in sc.followers]] = h
    settled, _ = snapshot(sc, Latest(frame=frame(sc, on)))
    assert settled["max_error"] < 1e-9
    for dims in (2, 3):
        cov = scenario("coverage", dims)
        yc = spread(cov, seed=dims)
        if dims == 2:
            yc[:, 2] = cov.coverage.altitude_m
        rho = density_at(cov.density, 3.0, dims)
        cv, _ = snapshot(cov, Latest(frame=frame(cov, yc), rho=rho))
        lo, hi = coverage_space(cov)
        c, _ = centroids_and_cost(yc[:, :dims], rho, lo, hi)
        for k, v in enumerate(cv["vehicles"]):
            np.testing.assert_allclose(v["target"][:dims], c[k], atol=1e-4)
            if dims == 2:
                assert v["target"][2] == cov.coverage.altitude_m
        gaps = scene.errors(cov, yc, rho)
        assert cv["worst"] == max(gaps, key=gaps.get)


def test_trails_keep_the_last_seconds_and_start_anew_with_a_new_run():
    by = {"a": (0.0, 0.0, 1.0)}
    trails: dict = {}
    for k in range(100):  # 1 s at 100 Hz
        trails = view_state.extend_trails(trails, k * 0.01, {"a": (k * 0.01, 0.0, 1.0)})
    ts = [t for t, _ in trails["a"]]
    assert trails["a"][-1] == (0.99, (0.99, 0.0, 1.0)) and ts[0] == 0.0  # ends at the vehicle
    assert all(b - a >= view_state.TRAIL_STEP_S - 1e-9 for a, b in zip(ts, ts[1:-1]))
    assert len(ts) == 11
    long = trails
    for k in range(100, 1000):  # to 10 s: the last TRAIL_S only
        long = view_state.extend_trails(long, k * 0.01, {"a": (k * 0.01, 0.0, 1.0)})
    ts = [t for t, _ in long["a"]]
    assert 9.99 - view_state.TRAIL_S <= ts[0] <= 9.99 - view_state.TRAIL_S + 0.1
    assert len(ts) <= view_state.TRAIL_S / view_state.TRAIL_STEP_S + 2
    assert view_state.extend_trails(long, 0.5, by) == {"a": ((0.5, (0.0, 0.0, 1.0)),)}
    sc = scenario("formation")
    y = spread(sc)
    past = None
    for k in range(5):  # the snapshots carry every vehicle's trail, drawn in the page
        y[:, 0] += 0.05
        view, past = snapshot(sc, Latest(frame=frame(sc, y, t=0.2 * k, tick=40 * k)), past)
    assert all(len(v["trail"]) == 5 for v in view["vehicles"])
    np.testing.assert_allclose([v["trail"][-1] for v in view["vehicles"]], y, atol=1e-4)


def chain34(tmp_path):
    """The scale benchmark's chain at 34 vehicles (bench/scale_scenarios.py): 0.3 m apart on
    one line across a 12 m region, 10 px on the page."""
    import sys
    sys.path.insert(0, str(ROOT / "bench"))
    import scale_scenarios

    path = tmp_path / "chain34.toml"
    path.write_text(scale_scenarios.formation_chain(34, 600.0, "chain34"))
    return path


def shown_boxes(view, name):
    """Each shown label's box and every vehicle's and target's mark in panel ``name`` [px]."""
    lo, hi = view["region"]["lo"], view["region"]["hi"]
    a, b = {"top": (0, 1), "side": (0, 2)}[name]
    k, w, h = view_labels.panel(lo, hi, a, b)
    labels, markers = {}, []
    for v in view["vehicles"]:
        if v["pos"] is None:
            continue
        x, y = view_labels.to_px(v["pos"], lo, hi, a, b, k)
        markers.append((v["id"], view_labels.marker_box(x, y, view_labels.MARKER_PX)))
        if v["target"] is not None:
            tx, ty = view_labels.to_px(v["target"], lo, hi, a, b, k)
            markers.append((v["id"] + " target", view_labels.marker_box(tx, ty, 5.0)))
        spot = v["label"][name]
        if spot is not None:
            labels[v["id"]] = view_labels.text_box(spot["x"], spot["y"], v["id"])
    return labels, markers, (w, h)


@pytest.mark.parametrize("seed", range(3))
def test_labels_never_overlap_at_34_vehicles(tmp_path, seed):
    """The 34-vehicle chain, on its line and jittered by up to 0.2 m: in each plane no shown
    label overlaps another, any vehicle or any optimum's mark, each stays in its panel, the
    worst vehicle's is shown, and most are (the rest hidden, never drawn over another)."""
    sc = load_scenario(chain34(tmp_path))
    y = np.array([v.initial for v in sc.vehicles])
    y += np.random.default_rng(seed).uniform(-0.2, 0.2, y.shape) * (seed > 0)
    view, _ = snapshot(sc, Latest(frame=frame(sc, y)))
    assert len(view["vehicles"]) == 34
    for name in ("top", "side"):
        labels, markers, (w, h) = shown_boxes(view, name)
        boxes = list(labels.items())
        for i, (u, bu) in enumerate(boxes):
            assert bu.x0 >= 0 and bu.x1 <= w and bu.y0 >= 0 and bu.y1 <= h, (name, u)
            for v, bv in boxes[i + 1:]:
                assert not bu.overlaps(bv), (name, u, v)
            for v, bm in markers:
                assert not bu.overlaps(bm), (name, u, v)
        assert view["worst"] in labels
        print(f"{name}: {len(labels)} of 34 labels shown (seed {seed})")
        assert len(labels) >= 30
    few, _ = snapshot(scenario("formation"), Latest(frame=frame(scenario("formation"),
                                                                spread(scenario("formation")))))
    assert all(v["label"]["top"] is not None and v["label"]["top"]["leader"] is None
               for v in few["vehicles"])  # five vehicles spread out: each labelled beside it


def test_a_label_is_hidden_rather_than_drawn_over_another():
    points = {f"v{k}": (100.0 + 0.5 * k, 100.0) for k in range(60)}  # 60 on 30 px
    placed = view_labels.place(points, {v: v for v in points}, sorted(points), (300.0, 200.0))
    shown = [s.box for s in placed.values() if s is not None]
    assert 0 < len(shown) < 60
    assert not any(a.overlaps(b) for i, a in enumerate(shown) for b in shown[i + 1:])
    assert placed["v0"] is not None  # the first in the order is placed first


def status(t, overruns, start_wall=None):
    return wire.Status(sender="plant", seq=1, t=t, role="plant", state="running",
                       start_wall=start_wall, host_counters=HostCounters(overruns=overruns))


def test_the_pace_says_how_far_realtime_is_behind_the_wall():
    start = 1.0e9
    pace = view_pace.Pace()
    for k in range(50):  # 10 s of frames, the run's clock at 0.7 of the wall's
        pace = view_pace.extend_pace(pace, 0.07 * k, start + 0.1 * k)
    hosts = {"plant": status(3.43, 0, start)}
    lag = view_pace.lateness("realtime", pace, hosts, 686)
    assert lag["behind_s"] == pytest.approx(4.9 - 3.43) and lag["since"] == "since the run started"
    assert lag["pace"] == pytest.approx(0.7) and lag["banner"]
    assert "1.5 s behind the wall clock since the run started" in lag["text"]
    assert "0.70x" in lag["text"]
    assert not view_pace.lateness("lockstep", pace, hosts, 686)["banner"]  # by design
    on_time = view_pace.Pace()
    for k in range(50):
        on_time = view_pace.extend_pace(on_time, 0.1 * k, start + 0.1 * k + 0.003)
    quiet = view_pace.lateness("realtime", on_time, {"plant": status(4.9, 2, start)}, 980)
    assert not quiet["banner"] and quiet["text"] == "" and quiet["behind_s"] < 0.01
    late = view_pace.lateness("realtime", on_time, {"plant": status(4.9, 400, start)}, 980)
    assert late["banner"] and "400 of 980 ticks (41 %) started late" in late["text"]
    # A replay puts the statuses of a run that started an hour ago: counted from the view's
    # first frame instead, and said so.
    old = view_pace.lateness("realtime", pace, {"plant": status(3.43, 0, start - 3600)}, 686)
    assert old["behind_s"] == pytest.approx(4.9 - 3.43)
    assert old["since"] == "since the view joined at t = 0.0 s"
    assert view_pace.lateness("realtime", view_pace.Pace(), {}, None)["behind_s"] is None
    restarted = view_pace.extend_pace(pace, 0.5, start + 20.0)
    assert restarted.first == (0.5, start + 20.0) and len(restarted.recent) == 1


def test_a_snapshot_of_a_late_realtime_run_raises_the_banner():
    sc = with_overrides(scenario("formation"), clock="realtime")
    y = spread(sc)
    past = None
    for k in range(30):  # frames heard at twice the run's pace: it runs at half speed
        latest = Latest(frame=frame(sc, y, t=0.1 * k, tick=20 * k), frame_wall=100.0 + 0.2 * k,
                        hosts={"plant": status(0.1 * k, 0, 100.0)})
        view, past = snapshot(sc, latest, past)
    assert view["pace"]["banner"] and view["pace"]["behind_s"] == pytest.approx(2.9)
    assert view["pace"]["pace"] == pytest.approx(0.5)


def test_the_server_declares_no_favicon_and_answers_one_with_nothing(tmp_path):
    import threading

    from feswarm.tools import view as tool

    sc = scenario("formation")
    hub = tool.Hub(sc, tool.Follower(sc), 10.0)
    hub.make()
    server = tool.Server(("127.0.0.1", 0), tool.handler_for(hub, tool.page()))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/"
        with urllib.request.urlopen(url, timeout=10) as r:
            assert b'<link rel="icon" href="data:,">' in r.read()
        with urllib.request.urlopen(url + "favicon.ico", timeout=10) as r:
            assert r.status == 204 and r.read() == b""
        assert state(url)["pace"]["banner"] is False
    finally:
        server.shutdown()
        server.server_close()


# -- the running process ---------------------------------------------------------------------


def start(swarm, out, scenario_name: str, *overrides: str, view: bool = True) -> str | None:
    """A run as ``Swarm.experiment`` starts it, with ``feswarm view --port 0`` following it
    from before the first tick (its URL is printed once it has subscribed): the URL."""
    sc = load_scenario(resolve_scenario(scenario_name))
    swarm.router()
    common = ["--scenario", scenario_name, *overrides]
    url = None
    if view:
        swarm.spawn("view", "view", *common, "--port", "0")
        url = wait_for_url(swarm, 60)
    swarm.spawn("monitor", "monitor", *common, "--out", str(out))
    if sc.kind == "coverage":
        swarm.spawn("density", "density", *common)
    for v in sc.ids:
        swarm.spawn(f"agent-{v}", "agent", *common, "--id", v)
    swarm.spawn("plant", "plant", *common)
    return url


def wait_for_url(swarm, timeout: float) -> str:
    log = swarm.workdir / "view.log"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in log.read_text().splitlines():
            if line.startswith("feswarm view: http://127.0.0.1:"):
                return line.split(": ", 1)[1].strip()
        assert swarm.procs["view"].poll() is None, swarm.logs()
        time.sleep(0.05)  # polling the log for a condition, with a deadline
    raise AssertionError("the view printed no URL\n" + swarm.logs())


def state(url: str) -> dict:
    with urllib.request.urlopen(url + "state", timeout=10) as r:
        return json.loads(r.read())


def chromium() -> str:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("no chromium binary (apt-get install chromium; .ci/run does it as root)")


def keep(shot):
    """A screenshot kept as a test artefact: in the test's folder, and in FESWARM_ARTEFACTS."""
    if os.environ.get("FESWARM_ARTEFACTS"):
        folder = os.environ["FESWARM_ARTEFACTS"]
        os.makedirs(folder, exist_ok=True)
        shutil.copy(shot, folder)


def open_page(playwright, url: str):
    """The page in headless Chromium, drawn once, and the list its console errors (and
    uncaught exceptions) go to: a test ends with that list empty."""
    browser = playwright.chromium.launch(executable_path=chromium())
    page = browser.new_page(viewport={"width": 1180, "height": 900})
    problems: list[str] = []
    page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(str(e)))
    page.goto(url)
    page.wait_for_function("Number(document.body.dataset.drawn) > 0", timeout=60_000)
    return browser, page, problems


#: Every drawn label's box and every vehicle's dot in each panel, as the browser lays them out.
BOXES_JS = """() => Object.fromEntries(["top", "side"].map(name => {
  const svg = document.getElementById(name), box = e => { const b = e.getBBox();
    return [b.x, b.y, b.x + b.width, b.y + b.height]; };
  return [name, {labels: [...svg.querySelectorAll("text[data-label]")].map(box),
                 dots: [...svg.querySelectorAll("[data-uav] > circle[r='6'], [data-target]")]
                   .map(box),
                 size: [svg.width.baseVal.value, svg.height.baseVal.value]}];
}))"""


def overlap(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def assert_labels_apart(page) -> dict:
    """No drawn label over another, over a vehicle's dot or over a target's mark, each
    inside its panel."""
    panels = page.evaluate(BOXES_JS)
    for name, p in panels.items():
        for i, a in enumerate(p["labels"]):
            assert a[0] >= 0 and a[1] >= 0 and a[2] <= p["size"][0] and a[3] <= p["size"][1]
            assert not any(overlap(a, b) for b in p["labels"][i + 1:]), (name, a)
            assert not any(overlap(a, d) for d in p["dots"]), (name, a)
    return panels


@pytest.mark.multiprocess
def test_the_page_shows_a_formation_flying(swarm, tmp_path):
    chromium()
    sync_api = pytest.importorskip("playwright.sync_api")
    url = start(swarm, tmp_path / "out", "formation", "--duration", "600")
    swarm.wait_for_time("formation", "f1", 0.5)
    with sync_api.sync_playwright() as p:
        browser, page, problems = open_page(p, url)
        try:
            for panel in ("top", "side"):
                assert page.locator(f"#{panel} [data-uav]").count() == 5
                assert page.locator(f"#{panel} [data-edge]").count() == 4  # the path graph
                assert page.locator(f"#{panel} [data-target]").count() == 3  # the optimum
                assert page.locator(f"#{panel} text[data-label]").count() == 5
            assert page.locator("#top [data-cell]").count() == 0
            # The error of each follower, the worst first, and the same one ringed.
            page.wait_for_function("document.querySelectorAll('#bars [data-bar]').length == 3",
                                   timeout=60_000)
            worst = page.locator("#bars [data-worst]").get_attribute("data-bar")
            assert worst in ("f1", "f2", "f3")
            assert page.locator("#top [data-worst]").get_attribute("data-uav") == worst
            # Trails grow as the run goes: every vehicle has one.
            page.wait_for_function("document.querySelectorAll('#top [data-trail]').length == 5",
                                   timeout=60_000)
            assert page.locator("#behind").is_hidden()  # lockstep: never behind
            assert_labels_apart(page)
            # The run advances on the page: its clock grows between two looks.
            t1 = float(page.locator("#clock").get_attribute("data-t"))
            page.wait_for_function(f"Number(document.getElementById('clock').dataset.t) > {t1}",
                                   timeout=60_000)
            t2 = float(page.locator("#clock").get_attribute("data-t"))
            assert t2 > t1 > 0
            page.wait_for_function("document.querySelector('#error [data-series]') !== null",
                                   timeout=60_000)
            assert "running" in page.locator("#phase").inner_text()
            shot = tmp_path / "view_formation.png"
            page.screenshot(path=str(shot), full_page=True)
            keep(shot)
            assert problems == []
        finally:
            browser.close()
    c = state(url)["counters"]
    assert c["frames_in"] == c["frames_shown"] + c["frames_dropped"] and c["rejected"] == 0
    assert c["served"] >= 2 and c["snapshots"] >= 2


@pytest.mark.multiprocess
def test_the_page_shows_coverage_cells_and_demand(swarm, tmp_path):
    chromium()
    sync_api = pytest.importorskip("playwright.sync_api")
    url = start(swarm, tmp_path / "out", "coverage2d", "--duration", "600")
    swarm.wait_for_time("coverage2d", "c1", 0.3)
    with sync_api.sync_playwright() as p:
        browser, page, problems = open_page(p, url)
        try:
            page.wait_for_function("document.querySelectorAll('#top [data-cell]').length == 4",
                                   timeout=60_000)
            assert page.locator("#top [data-uav]").count() == 4
            assert page.locator("#top [data-demand]").count() >= 1
            assert page.locator("#top [data-edge]").count() == 0
            # The centroids, once the demand is in: one per agent, and each agent's gap.
            page.wait_for_function(
                "document.querySelectorAll('#top [data-target]').length == 4", timeout=60_000)
            assert page.locator("#bars [data-bar]").count() == 4
            shot = tmp_path / "view_coverage2d.png"
            page.screenshot(path=str(shot), full_page=True)
            keep(shot)
            assert problems == []
        finally:
            browser.close()


@pytest.mark.multiprocess
def test_the_page_keeps_34_labels_apart_and_says_when_realtime_falls_behind(swarm, tmp_path):
    """A realtime plant flying the 34-vehicle chain (its agents stand-ins in this process,
    holding each vehicle at its start: one process, not 34): on the page no label is drawn
    over another or over a vehicle. Then the plant is stopped (SIGSTOP) until the view has
    heard nothing for 1.5 s and let go: its clock is now behind the wall's by that, and the
    page says so."""
    chromium()
    sync_api = pytest.importorskip("playwright.sync_api")
    path = chain34(tmp_path)
    sc = with_overrides(load_scenario(path), clock="realtime")
    common = ["--scenario", str(path), "--clock", "realtime"]
    swarm.router()
    swarm.spawn("view", "view", *common, "--port", "0")
    url = wait_for_url(swarm, 60)
    with client_session(swarm.endpoint) as session, StandInAgents(session, sc, sc.ids):
        plant = swarm.spawn("plant", "plant", *common, "--no-wait-monitor")
        swarm.wait_for_time(sc.name, "f01", 0.5)
        with sync_api.sync_playwright() as p:
            browser, page, problems = open_page(p, url)
            try:
                page.wait_for_function(
                    "document.querySelectorAll('#top [data-uav]').length == 34", timeout=60_000)
                panels = assert_labels_apart(page)
                print({name: len(q["labels"]) for name, q in panels.items()}, "labels of 34")
                assert all(len(q["labels"]) >= 30 for q in panels.values())
                assert page.locator("#bars [data-bar]").count() == 32
                before = state(url)["pace"]
                os.killpg(plant.pid, signal.SIGSTOP)
                try:
                    wait_until(lambda: (state(url)["counters"]["frame_age_s"] or 0) >= 1.5, 60)
                finally:
                    os.killpg(plant.pid, signal.SIGCONT)
                # A busy machine may have put the run behind before (a banner already up):
                # the stop adds its 1.5 s to that.
                lag = (before["behind_s"] or 0) + 1.4
                page.wait_for_function(
                    "!document.getElementById('behind').hidden && "
                    f"Number(document.getElementById('behind').dataset.behind) >= {lag}",
                    timeout=60_000)
                text, behind = page.evaluate(
                    "() => [document.getElementById('behind').textContent, "
                    "Number(document.getElementById('behind').dataset.behind)]")
                assert "behind the wall clock since the run started" in text, text
                assert f"clock is {behind:.1f} s behind" in text and behind >= lag
                shot = tmp_path / "view_chain34.png"
                page.screenshot(path=str(shot), full_page=True)
                keep(shot)
                assert problems == []
            finally:
                browser.close()


def wait_until(condition, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)  # polling a condition, with a deadline


def agent_counts(summary):
    return {name: (p.agent.msgs_in, p.agent.msgs_out, p.agent.steps)
            for name, p in summary.processes.items() if p.agent is not None}


@pytest.mark.multiprocess
def test_the_view_adds_no_message_to_agents(swarm, tmp_path):
    """A lockstep formation with the view and the same without: every agent counts the same
    messages in and out, and the view heard every frame the monitor recorded."""
    url = start(swarm, tmp_path / "with", "formation", "--duration", "1")
    with_view = finish(swarm, tmp_path / "with", skip=("view",))
    # The monitor's last frames may still be on their way to the view when the run ends.
    wait_until(lambda: state(url)["counters"]["frames_in"] >= with_view.samples, 30)
    c = state(url)["counters"]
    assert c["frames_in"] == with_view.samples == 201
    assert c["rejected"] == 0
    print(f"view: {c['frames_in']} frames heard, {c['frames_shown']} shown, "
          f"{c['snapshots']} snapshots, {c['cpu_following_ms']} ms CPU while following")
    alone = Swarm(tmp_path / "alone")
    (tmp_path / "alone").mkdir()
    try:
        start(alone, tmp_path / "alone" / "out", "formation", "--duration", "1", view=False)
        without = finish(alone, tmp_path / "alone" / "out")
    finally:
        alone.stop()
    assert agent_counts(with_view) == agent_counts(without)
    assert len(agent_counts(without)) == 5
    host = [p.host for p in with_view.processes.values() if p.host is not None]
    host_alone = [p.host for p in without.processes.values() if p.host is not None]
    assert [h.pose_puts for h in host] == [h.pose_puts for h in host_alone]
