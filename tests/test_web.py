"""The web map (dscvf_gcs/web), the replay of a run folder, --forward (link/forward.py) and the progress line.

The server is the real aiohttp one on loopback, read over real HTTP and websocket; forwarding goes through real UDP
sockets with pymavlink on both ends (an aircraft, fakes.FakePlane, and a pymavlink "QGC"). The browser tests drive
Debian's chromium through Playwright and skip, saying why, when either is absent; tests/test_web_sitl.py loads the
page during a real SITL flight.
"""
import io
import json
import math
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from dscvf_gcs.link import FleetLink
from dscvf_gcs.mission import load_plan, resolved_dict
from dscvf_gcs.palette import sysid_colour
from dscvf_gcs.recorder import History, json_safe
from dscvf_gcs.station.setup import setup_from_plan
from dscvf_gcs.status import ProgressLine, progress_line
from dscvf_gcs.web.live import LiveSource
from dscvf_gcs.web.replay import ReplaySource, RunFolderInvalid
from dscvf_gcs.web.server import WebAddressError, WebServer, exposure_warning, parse_address
from dscvf_gcs.web.snapshot import Capture, Timeline, compact, frame, mission_view
from fakes import FakePlane, wait_for
from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "loiter.yaml"
pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def setup():
    return setup_from_plan(load_plan(MISSION))


def capture(setup, t_s=12.0, dw=0.0, avoiding=(), gamma=None, turn=None):
    """A step of the loiter fleet: every aircraft 10 m outside its virtual point, commanded."""
    n = len(setup.aircraft)
    w = np.array([a.w_star for a in setup.aircraft]) + 0.3 + dw
    path = setup.paths[0]
    vp = np.asarray(path.f(w))
    pos = vp * (1 + 10.0 / np.linalg.norm(vp, axis=1))[:, None]
    av = np.zeros(n, dtype=bool)
    av[list(avoiding)] = True
    return Capture(t_s=t_s, pos_m=pos, course_rad=np.full(n, math.pi / 2), speed_mps=np.full(n, 22.0), w=w,
                   path_error_m=np.full(n, 10.0), coordination_error=np.linspace(-0.02, 0.02, n), avoiding=av,
                   gamma=np.full(n, np.nan) if gamma is None else np.asarray(gamma, dtype=float),
                   turn_rate_cmd_rps=np.zeros(n) if turn is None else np.asarray(turn, dtype=float),
                   turn_limit_rps=np.full(n, 0.4), controlled=np.ones(n, dtype=bool), states=["engaged"] * n,
                   modes=["GUIDED"] * n, link_age_s=np.full(n, 0.05),
                   rows=[{"sysid": a.sysid, "state": "engaged", "mode": "GUIDED", "airspeed_mps": 22.0,
                          "roll_deg": 3.0, "path_error_m": 10.0, "coordination_error": 0.01, "nearest": "-",
                          "link_age_s": 0.05} for a in setup.aircraft])


# ------------------------------------------------------------------------------------------------ addresses
def test_web_address_parsing_and_exposure_warning():
    assert parse_address("8080") == ("127.0.0.1", 8080)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:0") == ("::1", 0)
    for bad, what in (("http", "not a number"), ("localhost:99999", "outside 0..65535")):
        with pytest.raises(WebAddressError, match=f"--web .*{what}.*Fix:"):
            parse_address(bad)
    assert exposure_warning("127.0.0.1", 8080) is None and exposure_warning("localhost", 1) is None
    assert "no authentication" in exposure_warning("0.0.0.0", 8080)


def test_cli_refuses_a_bad_web_address_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(MISSION), "--web", "port",
                           "--out", str(tmp_path / "run")], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2
    assert "--web 'port': the port is not a number. Fix:" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------------------------------ snapshot
def test_frame_has_the_documented_fields_and_geometry(setup):
    view = mission_view(setup)
    n = len(setup.aircraft)
    turn = np.zeros(n)
    turn[1] = -0.39                         # sysid 2 turns right at 97 % of ū
    cap = capture(setup, avoiding=[0, 2], gamma=[0.5, np.nan, np.nan, np.nan], turn=turn)
    fr = json.loads(json.dumps(frame(view, cap), allow_nan=False))     # plain JSON
    assert set(fr) >= {"t_s", "aircraft", "edges", "mission", "rows"} and fr["mission"] == "loiter"
    for i, a in enumerate(fr["aircraft"]):
        assert {"sysid", "lat", "lon", "east_m", "north_m", "course_deg", "mode", "state", "link_age_s", "w",
                "path_error_m", "avoiding", "colour", "vp_east_m", "vp_north_m"} <= set(a)
        assert a["colour"] == sysid_colour(a["sysid"])
        lat, lon, _ = view.frame.to_geodetic(cap.pos_m[i, 0], cap.pos_m[i, 1])
        assert (a["lat"], a["lon"]) == pytest.approx((float(lat), float(lon)), abs=1e-6)
        # f(w) is on the path, the aircraft 10 m outside it (the capture)
        assert math.hypot(a["east_m"] - a["vp_east_m"], a["north_m"] - a["vp_north_m"]) == pytest.approx(10, abs=0.2)
        assert a["course_deg"] == pytest.approx(0.0)       # ENU course π/2 is north: compass 0°
    ac = fr["aircraft"]
    # an episode has a latched γ; avoiding without one is the tower guard (field/dscvf.py Commands.avoiding)
    assert (ac[0]["episode"], ac[0]["guard"]) == (True, False) and (ac[2]["episode"], ac[2]["guard"]) == (False, True)
    assert not ac[1]["avoiding"] and ac[1]["turn_use"] == pytest.approx(0.975) and ac[1]["turn_sign"] == -1
    assert ac[1]["turn_radius_m"] == pytest.approx(22.0 / 0.4)          # ρ = V_g/ū
    # each edge: w_i − w_j − (w*_i − w*_j); the capture shifts every w alike, so every edge is at 0
    assert len(fr["edges"]) == len(setup.resolved["resolved"]["edges_sysids"]) > 0
    assert all(e["error"] == pytest.approx(0.0, abs=1e-9) for e in fr["edges"])
    cap.w[0] += 0.05
    e = [e for e in frame(view, cap)["edges"] if 1 in (e["a"], e["b"])]
    assert e and all(abs(x["error"]) == pytest.approx(0.05, abs=1e-4) for x in e)
    entry = compact(fr)
    assert entry["east_m"] == [a["east_m"] for a in ac] and entry["episode"] == [1, 0, 0, 0]


def test_mission_view_draws_paths_towers_and_discs(setup):
    m = mission_view(setup).json
    assert m["paths"] and len(m["paths"][0]["east_m"]) == 720 and m["paths"][0]["closed"]
    r_c = max(a.safety_radius_m for a in setup.aircraft)
    for j, t in enumerate(m["towers"]):
        r = float(setup.obstacle_radius_m[j])
        assert t["safety_radius_m"] == pytest.approx(r + r_c)
        assert t["repulsive_radius_m"] == pytest.approx(setup.options.k_s * r + r_c)     # R3
    assert [a["sysid"] for a in m["aircraft"]] == setup.sysids


def test_timeline_thins_and_keeps_its_span():
    tl = Timeline(cap=100)
    for k in range(1000):
        tl.add({"t_s": float(k)})
    entries = tl.entries()
    assert len(entries) < 100 and entries[0]["t_s"] == 0.0 and entries[-1]["t_s"] >= 900
    steps = np.diff([e["t_s"] for e in entries])
    assert np.all(steps == steps[0])                   # evenly spaced after thinning


def test_live_hook_copies_at_most_at_the_update_rate(setup):
    clock = [100.0]
    src = LiveSource(mission_view(setup), update_hz=10.0, clock=lambda: clock[0])

    class Station:                                      # the loop's attributes the hook reads
        pass

    import dscvf_gcs.web.live as live_mod
    made = []
    original = live_mod.capture_step
    live_mod.capture_step = lambda st, pic, dec, wall_s: made.append(wall_s) or capture(setup, t_s=wall_s)
    try:
        for k in range(100):                           # a 50 Hz loop for 2 s
            clock[0] = 100.0 + 0.02 * k
            src.hook(Station(), None, None)
    finally:
        live_mod.capture_step = original
    assert 19 <= len(made) <= 21 and src.captures == len(made)
    fr = src.latest()
    assert fr["t_s"] == pytest.approx(made[-1], abs=1e-3) and src.latest() is fr      # built once per capture


# ------------------------------------------------------------------------------------------------ server
def _get(url):
    with urllib.request.urlopen(url, timeout=10) as resp:
        return resp.status, resp.headers.get("Content-Type", ""), resp.read()


def test_server_serves_page_static_api_and_websocket(setup, tmp_path):
    (tmp_path / "events.jsonl").write_text(json.dumps({"event": "engage", "sysid": 1}) + "\n")
    src = LiveSource(mission_view(setup), tmp_path)
    with WebServer(src, "127.0.0.1", 0, push_hz=20.0) as server:
        base = server.url
        with pytest.raises(urllib.error.HTTPError) as err:
            _get(base + "api/fleet")
        assert err.value.code == 503                   # no step yet
        src._capture, src._version = capture(setup), 1
        status, ctype, body = _get(base + "api/fleet")
        fleet = json.loads(body)
        assert status == 200 and "json" in ctype and [a["sysid"] for a in fleet["aircraft"]] == setup.sysids
        assert b"<canvas id=\"map\"" in _get(base)[2]
        for name in ("app.js", "style.css"):
            assert _get(base + "static/" + name)[0] == 200
        assert json.loads(_get(base + "api/mission")[2])["name"] == "loiter"
        assert json.loads(_get(base + "api/info")[2])["live"] is True
        assert json.loads(_get(base + "api/events")[2])["events"][0]["event"] == "engage"
        assert len(json.loads(_get(base + "api/timeline")[2])["entries"]) == 1
        messages = _ws_messages(server.port, 1.0)
    assert len(messages) >= 10                          # 20 Hz for 1 s (≥ 5 Hz is the page's need)
    assert messages[0]["frame"]["t_s"] == fleet["t_s"]


def _ws_messages(port, seconds):
    import asyncio

    import aiohttp

    async def read():
        out = []
        async with aiohttp.ClientSession() as session:
            async with session.ws_connect(f"http://127.0.0.1:{port}/ws") as ws:
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    msg = await ws.receive(timeout=2.0)
                    out.append(json.loads(msg.data))
        return out
    return asyncio.run(read())


def test_server_reports_a_port_in_use(setup):
    src = LiveSource(mission_view(setup))
    with WebServer(src, "127.0.0.1", 0) as first:
        with pytest.raises(OSError, match=r"--web 127.0.0.1:\d+: cannot serve there .*Fix:"):
            WebServer(src, "127.0.0.1", first.port).start()


# ------------------------------------------------------------------------------------------------ replay
def make_run_folder(folder: Path, setup, steps=300, complete=True) -> Path:
    """A run folder as recorder.py writes one: the loiter fleet flying its circle at 10 Hz."""
    folder.mkdir(parents=True)
    import yaml
    (folder / "mission.resolved.yaml").write_text(yaml.safe_dump(json_safe(resolved_dict(load_plan(MISSION))),
                                                                 sort_keys=False))
    hist = History(setup.sysids)
    path = setup.paths[0]
    w_star = np.array([a.w_star for a in setup.aircraft])
    for k in range(steps):
        w = w_star + 0.01 * k
        hist.append(0.1 * k, np.asarray(path.f(w)), np.ones(4, dtype=bool), np.full(4, 3.0), np.zeros(4),
                    np.full(4, np.nan), np.zeros(4), np.zeros(4), w)
    hist.save(folder / "history.npz")
    (folder / "summary.json").write_text(json.dumps({"mission": "loiter", "complete": complete,
                                                     "written_wall_s": 12.5, "speedup": 5}))
    (folder / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in (
        {"event": "mode_changed", "sysid": 2, "old": "GUIDED", "new": "FBWA", "wall_time_utc": "x"},
        {"event": "takeover", "sysid": 2, "vehicle_time_s": 20.0, "mode": "FBWA"},
        {"event": "engage", "sysid": 1, "vehicle_time_s": 0.0})))
    return folder


def test_replay_source_reads_a_run_folder(setup, tmp_path):
    src = ReplaySource(make_run_folder(tmp_path / "run", setup))
    assert src.note == "" and src.info()["complete"] is True and src.info()["live"] is False
    tl = src.timeline()
    assert len(tl) == 300 and tl[0]["t_s"] == 0.0 and tl[-1]["t_s"] == pytest.approx(29.9)
    # positions as recorded; the track's course: the circle's tangent
    assert tl[50]["east_m"][0] == pytest.approx(float(setup.paths[0].f(np.array([0.5]))[0, 0]), abs=0.1)
    assert tl[199]["state"][1] == "waiting" and tl[200]["state"][1] == "taken_over"      # from the events
    assert tl[150]["state"][0] == "engaged"
    assert src.latest()["t_s"] == tl[-1]["t_s"]


def test_replay_refuses_what_is_not_a_run_folder_in_one_line(setup, tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(RunFolderInvalid, match="not a run folder .*Fix:"):
        ReplaySource(tmp_path / "empty")
    with pytest.raises(RunFolderInvalid, match="not a folder"):
        ReplaySource(tmp_path / "nowhere")
    run = make_run_folder(tmp_path / "run", setup)
    (run / "history.npz").unlink()
    with pytest.raises(RunFolderInvalid, match="no history.npz.*Fix:"):
        ReplaySource(run)
    for args, needle in (([str(tmp_path / "empty")], "not a run folder"), ([str(run)], "no history.npz")):
        proc = subprocess.run([sys.executable, "-m", "dscvf_gcs.cli", "replay", *args, "--web", "127.0.0.1:0"],
                              capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert proc.returncode == 2 and needle in proc.stderr and "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1


def test_incomplete_run_folder_replays_with_a_note(setup, tmp_path):
    src = ReplaySource(make_run_folder(tmp_path / "run", setup, steps=40, complete=False))
    assert "incomplete run" in src.note and "12.5 s" in src.note and len(src.timeline()) == 40
    assert src.info()["complete"] is False and src.info()["message"] == src.note


# ------------------------------------------------------------------------------------------------ progress
def test_progress_line_names_time_engaged_and_worst_errors():
    rows = [{"state": "engaged", "path_error_m": 4.2, "coordination_error": -0.051},
            {"state": "engaged", "path_error_m": 12.5, "coordination_error": 0.01},
            {"state": "taken_over", "path_error_m": 99.0, "coordination_error": 0.9}]
    assert progress_line(40.2, rows, 300) == ("dscvf-gcs: t 40/300 s, engaged 2/3, worst path error 12.5 m, "
                                              "worst coordination error 0.051")
    assert "worst path error -" in progress_line(0.0, [{"state": "waiting", "path_error_m": math.nan}])


def test_progress_line_every_ten_vehicle_seconds():
    class Source:
        t_ctrl_s, rows = 0.0, [{"state": "engaged", "path_error_m": 1.0, "coordination_error": 0.0}]

    out = io.StringIO()
    src = Source()
    progress = ProgressLine(src, 100.0, enabled=False, stream=out)
    for t in np.arange(0.0, 35.0, 0.5):          # the thread's polls, one per half vehicle second
        src.t_ctrl_s = float(t)
        progress.poll()
    src.t_ctrl_s = 57.0                            # a poll that comes late prints once, then the next multiple
    progress.poll()
    src.t_ctrl_s = 59.5
    progress.poll()
    lines = out.getvalue().splitlines()
    assert [ln.split(",")[0] for ln in lines] == ["dscvf-gcs: t 10/100 s", "dscvf-gcs: t 20/100 s",
                                                  "dscvf-gcs: t 30/100 s", "dscvf-gcs: t 57/100 s"]


# ------------------------------------------------------------------------------------------------ forwarding
def test_forward_relays_the_fleet_and_passes_the_peers_command(tmp_path):
    """A pymavlink "QGC" on the forward URL hears the aircraft's heartbeats and positions; its COMMAND_LONG reaches
    the aircraft, is reported (forward_command) and recorded in the tlog; the ACK goes back to it; its heartbeat is
    an invited GCS's, not other_gcs."""
    qgc = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190,
                                     dialect="ardupilotmega")
    qgc_port = qgc.port.getsockname()[1]
    link = FleetLink(["udpin:127.0.0.1:0"], str(tmp_path / "fleet.tlog"), allowed_sysids={1, 2},
                     forward=[f"udpout:127.0.0.1:{qgc_port}"])
    link.start()
    planes = [FakePlane(link.local_ports()[0], sysid=s).start() for s in (1, 2)]
    try:
        assert wait_for(lambda: link.registry.sysids() == {1, 2}, 5.0)
        heard = {}
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not all(heard.get(s, set()) >= {"HEARTBEAT", "GLOBAL_POSITION_INT"}
                                                      for s in (1, 2)):
            msg = qgc.recv_match(blocking=True, timeout=0.2)
            if msg is not None:
                heard.setdefault(msg.get_srcSystem(), set()).add(msg.get_type())
        assert all(heard.get(s, set()) >= {"HEARTBEAT", "GLOBAL_POSITION_INT"} for s in (1, 2)), heard
        # the peer is heard on its own connection: its heartbeat first, then a command to aircraft 2
        qgc.mav.heartbeat_send(6, 8, 0, 0, 4)
        qgc.mav.command_long_send(2, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0)   # REQUEST_AUTOPILOT_CAPABILITIES
        assert wait_for(lambda: planes[1].commands(520), 5.0)
        assert not planes[0].commands(520)                      # addressed to 2 only
        ack = qgc.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0)
        assert ack is not None and ack.get_srcSystem() == 2 and ack.command == 520
        assert wait_for(lambda: [e for e in link.events if e["event"] == "forward_command"], 2.0)
        ev = [e for e in link.events if e["event"] == "forward_command"][0]
        assert (ev["sysid"], ev["message"], ev["command"], ev["commanded"]) == (2, "COMMAND_LONG", 520, False)
        assert [e for e in link.events if e["event"] == "forward_peer"]
        stats = link.stats()
        assert stats["other_gcs"] == [] and stats["forward"]["commands"] == 1
        assert stats["forward"]["packets_out"] > 0 and stats["forward"]["forward_acks"] == 1
        assert not [e for e in link.events if e["event"] == "foreign_command"]
    finally:
        for p in planes:
            p.stop()
        link.close()
        qgc.close()
    # the peer's command is in the tlog, beside the aircraft's packets
    log = mavutil.mavlink_connection(str(tmp_path / "fleet.tlog"), dialect="ardupilotmega")
    seen = []
    while (m := log.recv_match(type="COMMAND_LONG")) is not None:
        seen.append((m.get_srcSystem(), m.command))
    assert (255, 520) in seen


def test_forward_url_errors_name_the_url():
    with pytest.raises(ValueError, match="ws://qgc"):
        FleetLink(["udpin:127.0.0.1:0"], None, forward=["ws://qgc:14550"])


# ------------------------------------------------------------------------------------------------ browser
def browser_or_skip():
    """Playwright driving Debian's chromium (no browser download), or a skip saying what is missing."""
    import shutil
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install playwright; .ci/run installs it with the test extra)")
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium is not installed (apt-get install -y chromium; .ci/run does it as root)")
    return sync_playwright, exe


CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def open_page(pw, exe, tmp_path):
    profile = tmp_path / "chromium-profile"
    ctx = pw.chromium.launch_persistent_context(str(profile), executable_path=exe, headless=True, args=CHROMIUM_ARGS,
                                                viewport={"width": 1500, "height": 900})
    page = ctx.pages[0] if ctx.pages else ctx.new_page()
    errors = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    return ctx, page, errors


def colour_pixels(png: Path, hex_colour: str, tol: int = 10) -> int:
    import matplotlib.image as mpimg
    img = (mpimg.imread(png)[..., :3] * 255).astype(int)
    rgb = np.array([int(hex_colour[k:k + 2], 16) for k in (1, 3, 5)])
    return int((np.abs(img - rgb).max(axis=-1) <= tol).sum())


def check_screenshot(png: Path, sysids):
    """Not blank (the map's background alone is one colour) and every aircraft's colour drawn."""
    import matplotlib.image as mpimg
    img = (mpimg.imread(png)[..., :3] * 255).astype(int)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200
    for s in sysids:
        assert colour_pixels(png, sysid_colour(s)) > 40, f"sysid {s}'s colour is not on the screenshot"


def test_replay_page_in_a_real_browser(setup, tmp_path):
    sync_playwright, exe = browser_or_skip()
    src = ReplaySource(make_run_folder(tmp_path / "run", setup))
    with WebServer(src, "127.0.0.1", 0) as server, sync_playwright() as pw:
        ctx, page, errors = open_page(pw, exe, tmp_path)
        try:
            page.goto(server.url)
            page.wait_for_function("window.fleetState && window.fleetState.ready && "
                                   "Object.keys(window.fleetState.markers).length === 4", timeout=20000)
            state = page.evaluate("window.fleetState")
            assert state["mode"] == "replay" and state["displayedT"] == pytest.approx(29.9)
            end = {int(k): v for k, v in state["markers"].items()}
            assert set(end) == set(setup.sysids)
            # the slider back to the start: every marker moves to where the history has it then
            page.evaluate("(() => { const s = document.getElementById('slider'); s.value = 0; "
                          "s.dispatchEvent(new Event('input')); })()")
            page.wait_for_function("window.fleetState.displayedT === 0", timeout=5000)
            start = {int(k): v for k, v in page.evaluate("window.fleetState.markers").items()}
            f0 = np.asarray(setup.paths[0].f(np.array([a.w_star for a in setup.aircraft])))
            for i, s in enumerate(setup.sysids):
                assert (start[s]["east_m"], start[s]["north_m"]) == pytest.approx(tuple(f0[i]), abs=0.1)
                assert math.hypot(start[s]["x"] - end[s]["x"], start[s]["y"] - end[s]["y"]) > 20
            assert page.locator("#fleet-table tbody tr").count() == 4
            png = tmp_path / "replay.png"
            page.screenshot(path=str(png))
            check_screenshot(png, setup.sysids)
            assert not errors, errors
        finally:
            ctx.close()
