"""The operator's panel (diagrams/panel/): actions on the one executor, the page in a real browser.

The browser tests drive headless Chromium through its WebDriver (Debian's ``chromium``
and ``chromium-driver``, installed by ``.ci/run``; selenium from the test extra) and
assert what the station did (stage moves, the measured pole point, the stop), not what
the page says; they skip, naming what is missing, where there is no browser. Screenshots
go to the test's tmp output (``panel_*.png``). About three to five minutes of real time in
all: the panel runs the twin at real-time rate. Timing bounds are derived (the stop within
``stop_bound_sim`` simulated seconds, the simulation never ahead of the wall clock, the
readouts at most at the page's 10 Hz); achieved rates are ``microcmm bench --only panel``.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import time
import urllib.request

import numpy as np
import pytest

from diagrams.scenario import load_scenario
from systems import commands as C

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


def _browser_skip_reason() -> str:
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    if not CHROMIUM:
        return "no chromium binary (Debian: apt-get install chromium; .ci/run installs it)"
    if not CHROMEDRIVER:
        return "no chromedriver (Debian: apt-get install chromium-driver; .ci/run installs it)"
    return ""


# The prototype's positioning error bound: the stages' accuracy (90 um) plus backlash (45 um), the
# budget systems/job_spec.py's max_correction names; GoTo and jog land within it of the target.
POSITIONING = 135e-6  # [m]

from probing import FAST_PROBING  # noqa: E402 (tests/probing.py)

needs_browser = pytest.mark.skipif(bool(_browser_skip_reason()), reason=_browser_skip_reason() or "-")


LAST_RP = []  # the panel under test, for the timeout messages


def open_page(d, url):
    """Load the panel page in the WebDriver ``d`` and wait for its first readouts; returns ``el(id)``."""
    from selenium.webdriver.common.by import By

    d.get(url)
    el = lambda i: d.find_element(By.ID, i)  # noqa: E731
    wait_until(lambda: el("mode").text not in ("", "-"), 20, "the first readouts")
    return el


def wait_until(fn, timeout: float, what: str, poll: float = 0.05):
    """fn() until truthy (returns it); a failure names ``what``, the last value and the panel's state."""
    end = time.monotonic() + timeout
    v = None
    while time.monotonic() < end:
        v = fn()
        if v:
            return v
        time.sleep(poll)
    extra = ""
    if LAST_RP:
        s = LAST_RP[-1].panel.state()
        extra = (f"; panel: mode {s['mode']}, fault {s['fault']!r}, stages {s['stage_status']}, "
                 f"reasons {s['reasons']}, messages {[m['text'] for m in s['messages']][-4:]}")
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (last: {v!r}){extra}")


def get_state(url):
    return json.loads(urllib.request.urlopen(url + "api/state", timeout=10).read())


def post(url, body):
    req = urllib.request.Request(url + "api/action", data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json"})
    return json.loads(urllib.request.urlopen(req, timeout=10).read())


def idle(rp):
    """The panel may move again: nothing in flight, the executor IDLE, the stages idle."""
    if not LAST_RP or LAST_RP[-1] is not rp:
        LAST_RP.append(rp)
    s = rp.panel.state()
    return not s["reasons"]["jog"] and s["mode"] == "IDLE" and (s["stage_status"] is None or
                                                               all(v == 0 for v in s["stage_status"]))


def _nice_driver() -> str:
    """A chromedriver launcher at nice 10 that may not lower it (``setpriv`` drops CAP_SYS_NICE where
    it exists); a shell script in a temporary directory."""
    import tempfile

    path = os.path.join(tempfile.gettempdir(), f"microcmm-nice-chromedriver-{os.getpid()}")
    if not os.path.exists(path):
        drop = "setpriv --bounding-set -sys_nice --inh-caps -sys_nice " if shutil.which("setpriv") else ""
        with open(path, "w") as f:
            f.write(f'#!/bin/sh\nexec {drop}nice -n 10 "{CHROMEDRIVER}" "$@"\n')
        os.chmod(path, 0o755)
    return path


def make_driver():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    o = webdriver.ChromeOptions()
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1500,950",
              "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--ignore-gpu-blocklist"):
        o.add_argument(a)
    o.binary_location = CHROMIUM
    # The browser is the test's harness, not the system under test: it runs at a lower priority
    # (nice 10, inherited by every process the driver starts, and without CAP_SYS_NICE: run as root,
    # Chromium otherwise raises its GPU process, the software WebGL here, to nice -8), so that on this
    # 2-core machine it does not starve the real-time simulation and the emulators' serial replies
    # (a Zaber reply later than its 0.2 s timeout is a lost stage). At the machine the operator's
    # browser draws with a GPU.
    wrapper = _nice_driver()
    d = webdriver.Chrome(options=o, service=Service(wrapper))  # the Debian driver: nothing downloaded
    d.set_script_timeout(120)  # generous: other work on this 2-core machine slows the software WebGL
    d.set_page_load_timeout(120)
    return d


def wait_until_view(d, timeout: float = 60.0, name: str = "points"):
    """The page's Meshcat frame has its viewer and the object ``name``, and has rendered two frames
    since (three.js counts the frames it renders: ``renderer.info.render.frame``)."""
    from selenium.webdriver.common.by import By

    d.switch_to.frame(d.find_element(By.ID, "meshcat"))
    try:
        wait_until(lambda: d.execute_script(
            f"return typeof viewer !== 'undefined' && viewer.scene.getObjectByName('{name}') !== undefined;"),
            timeout, f"the Meshcat view with {name}")
        d.execute_script("viewer.set_dirty && viewer.set_dirty();")
        f0 = d.execute_script("return viewer.renderer.info.render.frame;")
        wait_until(lambda: d.execute_script("viewer.set_dirty && viewer.set_dirty(); "
                                            "return viewer.renderer.info.render.frame;") >= f0 + 2,
                   timeout, "two rendered frames of the Meshcat view")
    finally:
        d.switch_to.default_content()


def stop_bound_sim(m) -> float:
    """Simulated seconds from a Stop put on the queue to the stages reported idle, at most [s]: the
    snapshot the sender saw is up to one chunk old, the executor acts within 2 ticks, the stages
    decelerate from their speed limit (v / a), the motor model reports at its update period (2 of
    them), and the idle is seen in the next chunk's snapshot."""
    sc, st = m.scenario, m.machine.stage
    mo = sc.devices.motors
    v = mo.speed or st.max_speed
    a = mo.acceleration or st.max_acceleration
    return 2 * m.chunk + 2.0 / sc.job.control_rate + v / a + 2 * mo.update_period


class IdleWatch:
    """Listener (simulator thread): (simulated time, every stage idle) of each snapshot after ``arm()``."""

    def __init__(self, m):
        self.m, self.rows, self.armed = m, [], False
        m.add_listener(self)

    def arm(self):
        self.rows, self.armed = [], True

    def __call__(self, snap):
        if self.armed:
            self.rows.append((float(snap.t), bool(np.all(np.asarray(snap.stage_status, float) == 0))))

    def idle_after(self, t0: float):
        """Simulated time of the first snapshot after ``t0`` with every stage idle (None: not yet)."""
        return next((t for t, ok in list(self.rows) if t > t0 and ok), None)

    def close(self):
        self.m.remove_listener(self)


def stages_moving(m) -> bool:
    """Some stage reports moving (Zaber status 20)."""
    return bool(np.any(np.asarray(m.snapshot().stage_status, float) == 20))


def assert_stopped_in_time(rp, watch, what: str, after: float):
    """The panel sends a Stop after the wall time ``after`` (time.monotonic) and the stages are idle
    within ``stop_bound_sim`` simulated seconds of it."""
    wait_until(lambda: rp.panel.last_stop is not None and rp.panel.last_stop["wall"] > after, 15,
               f"the panel's Stop ({what})")
    t_stop = rp.panel.last_stop["t"]
    wait_until(lambda: watch.idle_after(t_stop) is not None, 30, f"the stages idle after {what}")
    dt = watch.idle_after(t_stop) - t_stop
    bound = stop_bound_sim(rp.machine)
    print(f"{what}: stages idle {dt:.3f} s (simulated) after the Stop was sent; bound {bound:.3f} s")
    assert 0 < dt <= bound, (dt, bound)


def assert_never_ahead_of_wall(m):
    """At real-time rate the Simulator never runs ahead of the wall clock (its target rate): the
    simulated time is at most the wall time since Initialize plus one step (at most one executor
    period between events)."""
    snap = m.snapshot()
    lead = snap.t - (snap.wall - m.wall0)
    assert lead <= 1.0 / m.scenario.job.control_rate, (snap.t, snap.wall - m.wall0)


# --------------------------------------------------------------------------
# Parsing and refusals (no motion)
# --------------------------------------------------------------------------
def test_parse_direction_and_numbers():
    from diagrams.panel.controller import parse_direction, parse_number

    assert np.allclose(parse_direction("-z"), [0, 0, -1])
    assert np.allclose(parse_direction("x"), [1, 0, 0])
    assert np.allclose(parse_direction("1, 1, 0"), np.array([1, 1, 0]) / math.sqrt(2))
    with pytest.raises(ValueError, match="'up'"):
        parse_direction("up")
    with pytest.raises(ValueError, match="zero"):
        parse_direction("0,0,0")
    with pytest.raises(ValueError, match=r"GoTo x \[mm\] = '1,5': not a number"):
        parse_number("1,5", "GoTo x [mm]")
    with pytest.raises(ValueError, match="'nan'"):
        parse_number("nan", "v")


def test_cli_refuses_bad_arguments(capsys):
    """microcmm panel: device options without --hardware, --hardware without devices: exit 2, nothing started."""
    from diagrams.cli import main

    assert main(["panel", "--emulate"]) == 2
    assert "need --hardware" in capsys.readouterr().err
    assert main(["panel", "--hardware"]) == 2
    assert "--emulate" in capsys.readouterr().err
    assert main(["panel", "--hardware", "--emulate", "--motors", "/dev/null"]) == 2
    assert "do not give" in capsys.readouterr().err


# --------------------------------------------------------------------------
# The same panel on the hardware station (sim-backed emulators). First in the file: no other
# real-time machine (the module fixtures below) shares the process with its emulators.
# --------------------------------------------------------------------------
@needs_browser
def test_browser_drives_hardware_station_through_emulators(tmp_path):
    from selenium.webdriver.common.by import By

    from diagrams.panel import start_panel

    sc = load_scenario(None, overrides=["components.ideal=true"])
    for attempt in (1, 2):
        rp = start_panel(sc, emulate=True, client_timeout=10.0)
        m = rp.machine
        assert m.hardware and rp.emulators is not None
        wait_until(lambda: idle(rp) or m.snapshot().mode == "FAULT", 30, "the machine idle")
        if m.snapshot().mode != "FAULT":
            break
        # Seen only on this machine loaded far beyond its cores (and without the panel too: a bare
        # SimMachine(hardware=True) on the emulators): a stage reported stalled at rest before any
        # command. Once, said plainly, the emulators started again; a second time fails.
        fault = f"{m.snapshot().fault}; device: {m.snapshot().hardware_fault or '-'}"
        rp.close()
        assert attempt == 1, (f"the emulated hardware faulted twice before any command: {fault} "
                              f"(load average {os.getloadavg()})")
        print(f"\nhardware: faulted at rest before any command ({fault[:160]}; load average "
              f"{os.getloadavg()[0]:.1f}); emulators started again")
    d = make_driver()
    try:
        d.get(rp.url)
        el = lambda i: d.find_element(By.ID, i)  # noqa: E731
        wait_until(lambda: el("kind").text == "(hardware station)", 20, "the page on the hardware station")
        wait_until(lambda: idle(rp), 30, "the machine idle")
        el("home").click()
        wait_until(lambda: any("Home: done" in x["text"] for x in rp.panel.state()["messages"]), 60, "Home done")
        wait_until(lambda: idle(rp), 30, "idle after Home")
        z0 = np.array(m.snapshot().z_reported)
        truth0 = np.array(m.snapshot().true_tip)
        el("jog-x-plus").click()  # the default step: 1 mm
        wait_until(lambda: rp.panel.state()["reasons"]["jog"], 5, "the jog under way")
        wait_until(lambda: idle(rp), 60, "the jog done")
        z1 = np.array(m.snapshot().z_reported)
        truth1 = np.array(m.snapshot().true_tip)
        print(f"\nhardware jog: stages moved {np.round((z1 - z0) * 1e3, 4).tolist()} mm; the emulated truth "
              f"moved {np.round((truth1 - truth0) * 1e3, 4).tolist()} mm; rate {rp.panel.rates()['rtf']:.3f}")
        assert np.max(np.abs(z1 - z0)) > 0.2e-3  # the emulated stages moved (Zaber protocol)
        assert np.allclose(truth1 - truth0, [1e-3, 0, 0], atol=50e-6)
        s = rp.panel.state()
        assert s["hardware"] and s["laser_status"] == [0, 0, 0] and s["probe_triggered"] is False
        wait_until_view(d, name="machine")  # drawn by the panel from the reported stage heights
        assert rp.scene.error == ""
        d.save_screenshot(str(tmp_path / "panel_hardware.png"))
    finally:
        d.quit()
        rp.close()


@pytest.fixture(scope="module")
def kin_panel():
    """The kinematic twin (ideal components) at real-time rate behind the panel (the 3-D view drawn by
    the panel: no MultibodyPlant scene)."""
    from diagrams.panel import start_panel

    rp = start_panel(load_scenario(None, overrides=["components.ideal=true", *FAST_PROBING]), plant="kinematic",
                     client_timeout=60.0)
    yield rp
    rp.close()


def test_bad_input_refused_before_motion_and_faults_cleared(kin_panel):
    """Malformed numbers, a GoTo outside the envelope, an unknown program: refused, naming the value,
    and nothing moves; a PtMeas into air faults the executor, controls say why, Clear fault recovers."""
    rp = kin_panel
    url = rp.url
    wait_until(lambda: idle(rp), 30, "the panel idle")
    z0 = np.array(rp.machine.snapshot().z_reported)
    n0 = rp.machine.snapshot().n_events
    r = post(url, {"action": "goto", "x_mm": "2.2", "y_mm": "abc", "z_mm": "-300"})
    assert not r["ok"] and "GoTo y [mm] = 'abc': not a number" in r["message"]
    r = post(url, {"action": "goto", "x_mm": 2.2, "y_mm": 0.1, "z_mm": -200})
    assert not r["ok"] and "-200.0000) mm is outside the work envelope" in r["message"] and "z in [" in r["message"]
    r = post(url, {"action": "jog", "axis": "x", "step_mm": "1e3"})
    assert not r["ok"] and "1000" in r["message"]
    r = post(url, {"action": "jog", "axis": "w", "step_mm": 1})
    assert not r["ok"] and "'w'" in r["message"]
    r = post(url, {"action": "ptmeas", "direction": "sideways"})
    assert not r["ok"] and "'sideways'" in r["message"]
    r = post(url, {"action": "program", "program": "no_such_program"})
    assert not r["ok"] and "'no_such_program'" in r["message"] and "sphere" in r["message"]
    r = post(url, {"action": "program", "program": "ring_gauge"})
    assert not r["ok"] and "'ring' (ring" in r["message"] and "--part ring_gauge" in r["message"]
    r = post(url, {"action": "fly"})
    assert not r["ok"] and "'fly'" in r["message"]
    time.sleep(0.3)
    snap = rp.machine.snapshot()
    assert np.array_equal(snap.z_reported, z0) and snap.n_events == n0  # no command reached the executor
    # A probe into air: the executor faults ("did not trigger"); motion controls say why; Clear fault.
    assert post(url, {"action": "ptmeas", "direction": "+z", "distance_mm": "1"})["ok"]
    wait_until(lambda: rp.machine.snapshot().mode == "FAULT", 60, "the executor's fault")
    s = get_state(url)
    assert s["fault"] and "faulted" in s["reasons"]["goto"] and s["reasons"]["clear"] == ""
    r = post(url, {"action": "home"})
    assert not r["ok"] and "Clear fault first" in r["message"]
    assert post(url, {"action": "clear"})["ok"]
    wait_until(lambda: idle(rp), 30, "IDLE after Clear fault")
    s2 = get_state(url)
    assert s2["reasons"]["clear"] == "no fault to clear" and s2["fault"] == ""
    assert s2["last_fault"]["reason"] == s["fault"] and s2["last_fault"]["active"] is False  # kept, marked cleared


def test_closed_page_stops_the_machine_and_server_stays():
    """No page for client_timeout s while moving: the panel stops the stages; the server still answers."""
    from diagrams.panel import start_panel

    rp = start_panel(load_scenario(None, overrides=["components.ideal=true"]), plant="kinematic", view=False,
                     client_timeout=60.0)
    wait_until(lambda: idle(rp), 30, "the panel idle")
    rp.panel.client_timeout = 1.0
    try:
        rp.panel.note_client()
        assert post(rp.url, {"action": "jog", "axis": "y", "step_mm": 20})["ok"]  # ~10 s of motion
        wait_until(lambda: rp.machine.snapshot().mode in ("TRANSIT", "POSITION"), 10, "the jog moving")
        t_last = time.monotonic()  # no request from here on (the browser is gone)
        wait_until(lambda: idle(rp), 15, "the stop")
        z = np.array(rp.machine.snapshot().z_reported)
        waited = time.monotonic() - t_last
        msgs = [m["text"] for m in rp.panel.state()["messages"]]
        assert any("browser closed" in m for m in msgs), msgs
        assert any("jog y+20 mm: failed" in m for m in msgs), msgs
        time.sleep(0.5)
        assert np.allclose(rp.machine.snapshot().z_reported, z, atol=1e-9)  # the stages stay stopped
        assert waited < 8.0  # well before the 20 mm jog would have ended
        assert get_state(rp.url)["mode"] == "IDLE"  # the server is alive

        # A page that holds its /api/alive stream (as the page does) but asks for nothing for longer
        # than client_timeout: a hidden tab, its timers throttled. Nothing stops; closing the stream
        # (the browser closing the page) stops the jog.
        wait_until(lambda: idle(rp), 15, "idle before the stream case")
        alive = urllib.request.urlopen(rp.url + "api/alive", timeout=10)
        try:
            assert alive.readline().startswith(b"data: ")
            wait_until(lambda: rp.panel.pages_connected == 1, 5, "the page counted as connected")
            assert post(rp.url, {"action": "jog", "axis": "y", "step_mm": -20})["ok"]
            wait_until(lambda: stages_moving(rp.machine), 10, "the jog moving")
            time.sleep(3 * rp.panel.client_timeout)  # no requests (the stream's events are read by no one)
            assert rp.machine.snapshot().mode in ("TRANSIT", "POSITION"), rp.panel.state()["messages"][-3:]
            watch = IdleWatch(rp.machine)
            watch.arm()
        finally:
            t_closed = time.monotonic()
            alive.close()
        try:
            assert_stopped_in_time(rp, watch, "the closed stream", t_closed)
            print(f"the server noticed the closed stream {rp.panel.last_stop['wall'] - t_closed:.2f} s (wall) after")
        finally:
            watch.close()
        msgs = [m["text"] for m in rp.panel.state()["messages"]]
        assert any("connection closed" in m for m in msgs) and any("jog y-20 mm: failed" in m for m in msgs), msgs
    finally:
        rp.close()


PROGRAM_4 = """
name: sphere4
units: m
part:
  name: reference_sphere
  position: [0.0022, 0.0001, -0.3300]
  workpieces:
    - {name: reference_sphere, kind: sphere, position: [0, 0, 0], radius: 0.0125}
features:
  - {name: sphere, kind: sphere, workpiece: reference_sphere, n_points: 4}
evaluations:
  - {name: sphere_diameter, kind: diameter, features: [sphere], nominal: 0.025, tolerance: [-0.0002, 0.0002]}
"""


def test_program_file_points_fit_and_scene(kin_panel, tmp_path):
    """A program file run from the panel: its PtMeas go to the one executor, the sphere is fitted as its
    points arrive (against the true sphere: ideal components), the fit and the points drawn in Meshcat."""
    rp = kin_panel
    wait_until(lambda: idle(rp), 30, "the panel idle")
    prog = tmp_path / "sphere4.yaml"
    prog.write_text(PROGRAM_4)
    n0 = len(rp.machine.snapshot().points)
    r = post(rp.url, {"action": "program", "program": str(prog)})
    assert r["ok"], r
    assert "program sphere4 is running" in get_state(rp.url)["reasons"]["goto"]
    wait_until(lambda: rp.panel.program().state != "running", 150, "the program's end")
    p = rp.panel.program()
    assert p.state == "done" and p.n_done == 4, (p.state, p.message)
    assert len(rp.machine.snapshot().points) == n0 + 4  # the executor measured them (not a second machine)
    f = p.features[0].fit
    sph = next(w for w in rp.machine.scenario.workpieces if w.kind == "sphere")
    assert abs(f.radius - sph.radius) < 1e-6 and np.allclose(f.point, sph.position, atol=1e-6)
    ev = get_state(rp.url)["program"]["evaluations"][0]
    assert ev["name"] == "sphere_diameter" and abs(ev["value"] - 25.0) < 2e-3 and ev["verdict"] == "pass"
    wait_until(lambda: "sphere" in rp.scene._fits_drawn and rp.scene._n_points == n0 + 4, 5, "the fit drawn")
    if not _browser_skip_reason():  # the page with the program's result, and its program-file field
        from selenium.webdriver.common.by import By

        d = make_driver()
        try:
            d.get(rp.url)
            el = lambda i: d.find_element(By.ID, i)  # noqa: E731
            wait_until(lambda: "sphere4: done" in d.find_element(By.ID, "program-state").text, 30, "the result shown")
            assert "PASS" in d.find_element(By.ID, "evaluations").text
            wait_until_view(d)
            assert rp.scene.error == ""
            d.save_screenshot(str(tmp_path / "panel_program.png"))
            # the program-file field: it wins over the example (the page says so); Enter runs it
            assert el("run-what").text.startswith("runs the example ")
            missing = str(tmp_path / "no_such_program.yaml")
            el("program-file").send_keys(missing)
            assert el("run-what").text == f"runs the file {missing}"
            el("program-file").send_keys("\n")
            wait_until(lambda: "no_such_program.yaml" in el("last-message").text, 10, "the refusal naming the file")
            assert "on the panel's computer" in el("last-message").text
        finally:
            d.quit()


def click_meshcat_button(d, label: str):
    """Click the Meshcat control ``label`` (Drake's AddButton) inside the page's Meshcat frame."""
    from selenium.webdriver.common.by import By

    d.switch_to.frame(d.find_element(By.ID, "meshcat"))
    try:
        wait_until(lambda: d.execute_script("""
            const hits = [...document.querySelectorAll('li, button, div, span')].filter(
                e => e.children.length === 0 && e.textContent.trim() === arguments[0]);
            if (!hits.length) return 0;
            const li = hits[0].closest('li') || hits[0].closest('button') || hits[0];
            li.click();
            return hits.length;""", label), 60, f"the Meshcat control {label!r} in the frame")
    finally:
        d.switch_to.default_content()


@needs_browser
def test_browser_keys_fault_meshcat_stop_and_closed_browser(kin_panel, tmp_path):
    """Every keyboard shortcut (also with the jog step's list focused: its arrows jog, the step stays),
    the fault readout and its reason kept after Clear fault, the Meshcat Stop button, and a browser
    quit mid-jog: the stages stop and a new session on the same server drives the machine."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import Select

    rp = kin_panel
    m = rp.machine
    watch = IdleWatch(m)
    d = make_driver()
    try:
        el = open_page(d, rp.url)
        wait_until(lambda: idle(rp), 30, "the panel idle")
        wait_until(lambda: rp.panel.pages_connected >= 1, 10, "the page's alive stream")
        Select(el("jog-step")).select_by_visible_text("0.1")
        step = 0.1e-3
        body = d.find_element(By.TAG_NAME, "body")
        for target, key, delta in ((el("jog-step"), Keys.ARROW_LEFT, (-1, 0, 0)), (body, Keys.ARROW_RIGHT, (1, 0, 0)),
                                   (body, Keys.ARROW_UP, (0, 1, 0)), (body, Keys.ARROW_DOWN, (0, -1, 0)),
                                   (body, Keys.PAGE_UP, (0, 0, 1)), (body, Keys.PAGE_DOWN, (0, 0, -1))):
            before = np.array(m.snapshot().true_tip)
            n0 = len(m.events())
            target.send_keys(key)
            wait_until(lambda: len(m.events()) > n0, 5, f"the key {key!r} sending a command")
            wait_until(lambda: idle(rp), 30, f"the jog of key {key!r} done")
            moved = np.array(m.snapshot().true_tip) - before
            assert np.allclose(moved, np.asarray(delta) * step, atol=1e-6), (key, moved * 1e6)  # ideal components
        assert Select(el("jog-step")).first_selected_option.text == "0.1"  # the arrows did not change the step
        body.send_keys("h")
        wait_until(lambda: any("Home: done" in x["text"] for x in rp.panel.state()["messages"]), 60, "Home by H")
        wait_until(lambda: idle(rp), 30, "idle after H")
        assert np.allclose(m.snapshot().z_reported, m.machine.reference_heights, atol=1e-6)

        # A fault (a probe into air) shows its reason; after Clear fault the reason stays, marked cleared.
        Select(el("pt-dir")).select_by_visible_text("+z")
        el("pt-dist").send_keys("1")
        el("ptmeas").click()
        wait_until(lambda: m.snapshot().mode == "FAULT", 60, "the executor's fault")
        reason = m.snapshot().fault
        assert reason
        wait_until(lambda: el("fault").text == reason, 5, "the fault's reason in the page")
        assert "Clear fault first" in el("why-move").text and el("clear").get_attribute("disabled") is None
        el("clear").click()
        wait_until(lambda: idle(rp), 30, "IDLE after Clear fault")
        assert m.snapshot().fault == ""  # the executor cleared it; the panel keeps it
        wait_until(lambda: "cleared" in el("fault").text, 5, "the cleared fault in the page")
        assert reason in el("fault").text and el("clear").get_attribute("disabled") is not None

        # The Meshcat Stop button stops a jog.
        Select(el("jog-step")).select_by_visible_text("10")
        el("jog-y-plus").click()
        wait_until(lambda: stages_moving(m), 10, "the 10 mm jog moving")
        watch.arm()
        t_click = time.monotonic()
        click_meshcat_button(d, "Stop (Esc)")
        assert_stopped_in_time(rp, watch, "the Meshcat Stop button", t_click)
        wait_until(lambda: idle(rp), 10, "idle after the Meshcat Stop")

        def msgs():
            return [x["text"] for x in rp.panel.state()["messages"]]
        # the jog's end is logged by the panel's waiter for that command, which may come after the idle
        wait_until(lambda: any("jog y+10 mm: failed" in x for x in msgs()), 10, "the stopped jog's failure logged")
        assert any("STOP (the Meshcat Stop button)" in x for x in msgs()), msgs()
        assert rp.scene.error == ""

        # The browser quit mid-jog (no pagehide beacon: the process ends): the stages stop.
        el("jog-y-minus").click()
        wait_until(lambda: stages_moving(m), 10, "the jog moving")
        watch.arm()
        t_quit = time.monotonic()
    finally:
        d.quit()
    try:
        assert_stopped_in_time(rp, watch, "the closed browser", t_quit)
        print(f"closed browser: the Stop sent {rp.panel.last_stop['wall'] - t_quit:.2f} s (wall) after quit began")
        wait_until(lambda: idle(rp), 10, "idle after the closed browser")
        msgs = [x["text"] for x in rp.panel.state()["messages"]]
        assert any("jog y-10 mm: failed" in x for x in msgs), msgs
        assert any("connection closed" in x or "page was closed" in x for x in msgs[-4:]), msgs
    finally:
        watch.close()
    # The server is alive: a new browser session loads the page and moves the machine.
    d = make_driver()
    try:
        d.get(rp.url)
        el = lambda i: d.find_element(By.ID, i)  # noqa: E731
        wait_until(lambda: el("mode").text == "IDLE", 20, "the new page's readouts")
        z0 = np.array(m.snapshot().z_reported)
        el("jog-x-plus").click()  # the default step, 1 mm
        wait_until(lambda: rp.panel.state()["reasons"]["jog"], 5, "the new page's jog under way")
        wait_until(lambda: idle(rp), 30, "the new page's jog done")
        assert not np.allclose(m.snapshot().z_reported, z0, atol=1e-6)
        assert rp.scene.error == ""
    finally:
        d.quit()


# --------------------------------------------------------------------------
# The browser on the multibody twin
# --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def twin_panel():
    from diagrams.panel import start_panel

    rp = start_panel(load_scenario(None, overrides=FAST_PROBING), plant="multibody", client_timeout=10.0)
    assert rp.wait_scene(60) is not None, rp.scene.note
    yield rp
    rp.close()


@needs_browser
def test_browser_home_jog_probe_pole_program_stop(twin_panel, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import Select

    rp = twin_panel
    m = rp.machine
    mach = m.machine
    sphere = next(w for w in m.scenario.workpieces if w.kind == "sphere")
    rb = float(mach.probe.stylus_ball_radius)
    watch = IdleWatch(m)
    d = make_driver()
    try:
        el = open_page(d, rp.url)
        wait_until(lambda: el("meshcat").get_attribute("src").startswith("http"), 20, "the Meshcat frame")
        wait_until(lambda: idle(rp), 30, "the twin idle")

        # Home: the stages go to the preset's reference heights.
        el("home").click()
        wait_until(lambda: any("Home: done" in x["text"] for x in rp.panel.state()["messages"]), 60, "Home done")
        wait_until(lambda: idle(rp), 30, "idle after Home")
        z_home = np.array(m.snapshot().z_reported)
        assert np.allclose(z_home, mach.reference_heights, atol=5e-6)

        # Jog +x by 1 mm with the button, then -y by 1 mm with the keyboard (Down arrow).
        Select(el("jog-step")).select_by_visible_text("1")
        tip0 = np.array(m.snapshot().true_tip)
        el("jog-x-plus").click()
        wait_until(lambda: rp.panel.state()["reasons"]["jog"], 5, "the jog under way")
        wait_until(lambda: idle(rp), 60, "the x jog done")
        tip1 = np.array(m.snapshot().true_tip)
        assert not np.allclose(np.array(m.snapshot().z_reported), z_home, atol=1e-5)  # the stages moved
        assert np.allclose(tip1 - tip0, [1e-3, 0, 0], atol=POSITIONING), (tip1 - tip0) * 1e6
        d.find_element(By.TAG_NAME, "body").send_keys(Keys.ARROW_DOWN)
        wait_until(lambda: rp.panel.state()["reasons"]["jog"], 5, "the key jog under way")
        wait_until(lambda: idle(rp), 60, "the y jog done")
        tip2 = np.array(m.snapshot().true_tip)
        assert np.allclose(tip2 - tip1, [0, -1e-3, 0], atol=POSITIONING), (tip2 - tip1) * 1e6

        # GoTo 3 mm above the pole (typed), then PtMeas along -z with the surface 3 mm ahead.
        c = np.asarray(sphere.position, float)
        pole_centre = c + [0, 0, sphere.radius + rb]  # ball centre touching the pole [m]
        above = pole_centre + [0, 0, 3e-3]
        for k, v in zip(("goto-x", "goto-y", "goto-z"), above * 1e3):
            el(k).clear()
            el(k).send_keys(f"{v:.4f}")
        el("goto").click()
        wait_until(lambda: rp.panel.state()["reasons"]["goto"], 5, "the GoTo under way")
        wait_until(lambda: idle(rp), 90, "the GoTo done")
        assert np.allclose(m.snapshot().true_tip, above, atol=POSITIONING)
        Select(el("pt-dir")).select_by_visible_text("-z")
        el("pt-dist").send_keys("3")
        n_pts = len(m.snapshot().points)
        el("ptmeas").click()
        wait_until(lambda: len(m.snapshot().points) > n_pts, 90, "the pole point")
        wait_until(lambda: idle(rp), 30, "idle after PtMeas")
        p = m.snapshot().points[-1]
        e = np.asarray(p.tip) - pole_centre
        sig = np.sqrt(np.diag(np.asarray(p.cov)))
        pre = m.scenario.devices.probe.pretravel_z
        print(f"\npole point: error ({', '.join(f'{v * 1e6:+.2f}' for v in e)}) um; sigma "
              f"({', '.join(f'{v * 1e6:.2f}' for v in sig)}) um; nominal pre-travel {pre * 1e6:.1f} um")
        # within the error model: 4 sigma of the estimate, plus the probe's nominal pre-travel along z
        assert np.all(np.abs(e[:2]) < 4 * sig[:2] + 1e-6), e * 1e6
        assert abs(e[2]) < 4 * sig[2] + pre + 1e-6, e * 1e6
        # The readouts read back: the point in the table, the tip, the probe seated, the lasers valid.
        wait_until(lambda: len(el("points").find_elements(By.CSS_SELECTOR, "tbody tr")) == len(m.snapshot().points),
                   5, "the point in the table")
        row = el("points").find_elements(By.CSS_SELECTOR, "tbody tr")[-1].find_elements(By.TAG_NAME, "td")
        assert np.allclose([float(x.text) for x in row[1:4]], np.asarray(p.tip) * 1e3, atol=1e-4)
        time.sleep(0.3)
        shown = [float(v) for v in el("tip").text.split(" (")[0].split(",")]
        assert np.allclose(shown, np.asarray(m.snapshot().tip) * 1e3, atol=2e-3)
        assert el("probe").text == "seated" and el("lasers").text.count("ok") == 3
        assert el("mode").text == "IDLE"

        # Run the sphere program; once points arrive, Stop with the Stop control.
        Select(el("program-select")).select_by_visible_text("sphere")
        el("run-program").click()
        wait_until(lambda: (rp.panel.program() or 0) and rp.panel.program().n_done >= 1, 120, "a program point")
        wait_until(lambda: stages_moving(m), 30, "the stages moving")
        assert "program sphere is running" in el("why-move").text  # the controls say why they cannot act
        assert el("jog-x-plus").get_attribute("disabled") is not None
        n_at_stop = len(m.snapshot().points)
        z_before = np.array(m.snapshot().z_reported)
        watch.arm()
        t_click = time.monotonic()
        el("stop").click()
        assert_stopped_in_time(rp, watch, "the Stop button", t_click)
        wait_until(lambda: rp.panel.program().state == "stopped" and idle(rp), 10, "the stop")
        print(f"Stop button: the Stop reached the panel {rp.panel.last_stop['wall'] - t_click:.3f} s (wall) after "
              f"the click")
        z_stop = np.array(m.snapshot().z_reported)
        time.sleep(1.0)
        assert np.allclose(m.snapshot().z_reported, z_stop, atol=1e-9)  # the stages stay where they stopped
        assert len(m.snapshot().points) <= n_at_stop + 1  # nothing after the stop (a point in its READ may end)
        assert not np.allclose(z_before, z_stop, atol=1e-9)  # they were moving
        rates = rp.panel.rates()
        wait_until(lambda: el("readout-hz").text not in ("", "-"), 5, "the readout rate")
        hz = float(el("readout-hz").text)
        rtf_page = float(el("rtf").text)
        print(f"sim rate {rates['rtf']:.3f} x real time (page {rtf_page:.2f}); snapshots "
              f"{rates['snapshot_hz']:.1f} Hz; readouts {hz:.1f} Hz in the page; load {os.getloadavg()}")
        assert_never_ahead_of_wall(m)
        # the page asks every 100 ms and waits for each answer: at most 10 replies a second over its 2 s
        # window, plus one interval shortened by a late reply (20 / 1.9 s)
        assert 0 < hz <= 20 / 1.9, hz
        assert "sphere: stopped" in el("program-state").text
        wait_until_view(d)
        assert rp.scene.error == ""
        d.save_screenshot(str(tmp_path / "panel_twin.png"))
        print(f"screenshot {tmp_path / 'panel_twin.png'}")

        # Escape stops a jog in progress (the key, anywhere on the page).
        el("jog-step").click()
        Select(el("jog-step")).select_by_visible_text("10")
        el("jog-z-plus").click()
        wait_until(lambda: stages_moving(m), 10, "the 10 mm jog moving")
        watch.arm()
        t_key = time.monotonic()
        d.find_element(By.TAG_NAME, "body").send_keys(Keys.ESCAPE)
        assert_stopped_in_time(rp, watch, "the Escape key", t_key)
        wait_until(lambda: idle(rp), 10, "the stop on Escape")
        msgs = [x["text"] for x in rp.panel.state()["messages"]]
        assert any("STOP (the Escape key)" in x for x in msgs) and any("jog z+10 mm: failed" in x for x in msgs)

        # The 3-D view (the Meshcat page in the panel's frame): the plant's scene, the envelope and the
        # points; the camera on the envelope centre, the grid off.
        wait_until_view(d)
        assert rp.scene.error == ""
        el("meshcat").screenshot(str(tmp_path / "panel_meshcat.png"))
        d.switch_to.frame(el("meshcat"))
        try:
            names = d.execute_script("const out = []; viewer.scene.traverse(o => out.push(o.name)); return out;")
            grid = d.execute_script("return viewer.scene_tree.find(['Grid']).object.visible;")
            tgt = d.execute_script("return viewer.controls.target.toArray();")
        finally:
            d.switch_to.default_content()
        assert {"panel", "points", "envelope", "visualizer"} <= set(names), sorted(set(names))[:60]
        assert grid is False
        c = np.asarray(mach.envelope_centre)
        assert np.allclose(tgt, [c[0], c[2], -c[1]], atol=1e-6)  # three.js is y-up: (x, z, -y)
    finally:
        d.quit()
        watch.close()


# --------------------------------------------------------------------------
# The simulate --meshcat replay: framed on the envelope, no grid
# --------------------------------------------------------------------------
@needs_browser
def test_replay_view_framed_on_envelope(tmp_path):
    from diagrams.cli import main
    from analysis.machine import load_machine

    out = tmp_path / "sim"
    assert main(["simulate", "--plant", "kinematic", "--ideal", "--set", "job.n_points=2", "--out", str(out),
                 "--quiet", "--meshcat"]) == 0
    d = make_driver()
    try:
        d.get((out / "replay.html").as_uri())
        time.sleep(3.0)
        grid = d.execute_script("return viewer.scene_tree.find(['Grid']).object.visible;")
        tgt = np.array(d.execute_script("return viewer.controls.target.toArray();"))
        cam = np.array(d.execute_script(
            "const p = new viewer.camera.position.constructor(); viewer.camera.getWorldPosition(p); "
            "return p.toArray();"))
        d.save_screenshot(str(tmp_path / "replay.png"))
    finally:
        d.quit()
    mach = load_machine("thesis_prototype")
    c = np.asarray(mach.envelope_centre)
    assert grid is False
    assert np.allclose(tgt, [c[0], c[2], -c[1]], atol=1e-6)  # three.js y-up: (x, z, -y)
    dist = np.linalg.norm(cam - tgt)
    assert 0.5 * mach.envelope_size < dist < 5 * mach.envelope_size, dist  # close enough to read the envelope
