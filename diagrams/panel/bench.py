"""``microcmm bench --only panel``: the panel's real-time rate and readout rate, and where the time goes.

For each machine (kinematic twin with the panel's own 3-D drawing; multibody twin with
Drake's MeshcatVisualizer; multibody twin without a 3-D view) and each case (idle, a
jog of 2 mm back and forth, the ``sphere`` example program) the panel runs at real-time rate behind its HTTP server, with a client
doing what the page does (``GET /api/state`` every 100 ms, ``/api/alive`` held open) but
no browser (a browser's software WebGL is the test machine's cost, not the panel's).

Figures per machine and case (wall seconds ``w``, simulated seconds ``s``):

* ``rtf``: s / w over the case (1.0 = real time; never above 1: the Simulator's target rate);
* ``readout_hz``: state replies the client received per wall second (the page asks at 10 Hz);
* ``snapshot_hz``: live-machine snapshots per wall second (one per 0.05 s chunk: 20 Hz at real time);
* ``sim_cpu_per_sim_s``: CPU time of the simulator thread per simulated second (< 1: the
  thread could keep real time on one free core), split into ``listeners_cpu_per_sim_s``
  (the panel's snapshot listener and the Meshcat drawing, both on that thread) and the rest
  (the Simulator's AdvanceTo and the snapshot);
* ``load_before``, ``load_after``: the 1-minute load average (other work on the machine);
* ``multibody_browser_*`` (when Chromium and its WebDriver are installed): the multibody twin
  running the program with headless Chromium on the page: its rate, the simulator thread's CPU
  per simulated second, the browser's CPU per wall second (all its processes; software WebGL
  draws the Meshcat frame) and the readout rate the page shows.
"""
from __future__ import annotations

import json
import os
import threading
import time
import urllib.request


def _client(url: str, stop: threading.Event, got: list):
    """What the page does: the alive stream held open, the state asked for every 100 ms."""
    alive = urllib.request.urlopen(url + "api/alive", timeout=10)
    try:
        while not stop.is_set():
            t0 = time.monotonic()
            try:
                json.loads(urllib.request.urlopen(url + "api/state", timeout=10).read())
                got.append(time.monotonic())
            except OSError:
                pass
            stop.wait(max(0.0, 0.1 - (time.monotonic() - t0)))
    finally:
        alive.close()


class _Timed:
    """A listener wrapped to add its simulator-thread CPU time to ``cpu`` [s]."""

    def __init__(self, fn, cpu: list):
        self.fn, self.cpu = fn, cpu

    def __call__(self, snap):
        t0 = time.thread_time()
        try:
            self.fn(snap)
        finally:
            self.cpu[0] += time.thread_time() - t0


def measure_case(rp, case: str, duration: float) -> dict:
    """Run ``case`` ('idle', 'jog', 'program') for about ``duration`` wall s on the started panel ``rp``."""
    from systems import commands as C

    m, panel = rp.machine, rp.panel
    lcpu = [0.0]
    wrapped = []
    for fn in ([panel._on_snapshot] + ([rp.scene] if rp.scene is not None else [])):
        m.remove_listener(fn)
        wrapped.append(_Timed(fn, lcpu))
        m.add_listener(wrapped[-1])
    cpu = {}

    def sim_cpu():
        return time.thread_time()

    stop, got = threading.Event(), []
    client = threading.Thread(target=_client, args=(rp.url, stop, got), daemon=True)
    load0 = os.getloadavg()[0]
    client.start()
    time.sleep(0.5)
    cpu0 = m.call_on_sim_thread(sim_cpu)
    l0, s0, w0 = lcpu[0], m.snapshot().t, time.monotonic()
    n_snap0, n_got0 = panel._n_snap, len(got)
    end = w0 + duration
    sign = 1
    if case == "program":
        ok, msg = panel.run_program("sphere")
        if not ok:
            raise RuntimeError(f"bench: the sphere program did not start: {msg}")
    while time.monotonic() < end:
        if case == "jog" and not panel.busy_reason():
            panel.jog("x", 2.0 * sign)
            sign = -sign
        time.sleep(0.05)
    cpu["sim"] = m.call_on_sim_thread(sim_cpu) - cpu0
    s1, w1 = m.snapshot().t, time.monotonic()
    n_snap, n_got = panel._n_snap - n_snap0, len(got) - n_got0
    l1 = lcpu[0]
    stop.set()
    client.join(5)
    for w in wrapped:
        m.remove_listener(w)
        m.add_listener(w.fn)
    panel.stop(source="the benchmark")
    m.put(C.Stop())
    ds, dw = s1 - s0, w1 - w0
    return {"rtf": ds / dw, "readout_hz": n_got / dw, "snapshot_hz": n_snap / dw,
            "sim_cpu_per_sim_s": cpu["sim"] / ds, "listeners_cpu_per_sim_s": (l1 - l0) / ds,
            "load_before": load0, "load_after": os.getloadavg()[0]}


def _tree_cpu(pid: int) -> float:
    """CPU time [s] (user + system) of process ``pid`` and its descendants, from /proc (Linux)."""
    kids: dict[int, list] = {}
    cpu: dict[int, float] = {}
    tck = os.sysconf("SC_CLK_TCK")
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            f = open(f"/proc/{d}/stat").read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kids.setdefault(int(f[1]), []).append(int(d))
        cpu[int(d)] = (int(f[11]) + int(f[12])) / tck
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        total += cpu.get(p, 0.0)
        todo += kids.get(p, [])
    return total


def browser_case(duration: float = 10.0) -> dict:
    """The multibody twin running the sphere program with headless Chromium on the page (software
    WebGL, as in tests/test_panel.py): the rate, and the browser's CPU per wall second. Empty
    without selenium, chromium or chromedriver."""
    import shutil

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver_bin = shutil.which("chromedriver")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        return {}
    if not (chromium and driver_bin):
        return {}
    from diagrams.panel import start_panel
    from diagrams.scenario import load_scenario

    fast = ["job.approach_distance=1e-3", "job.approach_speed=2e-3", "job.retract_distance=1e-3"]
    rp = start_panel(load_scenario(None, overrides=fast), plant="multibody", client_timeout=60.0)
    o = webdriver.ChromeOptions()
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1500,950",
              "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--ignore-gpu-blocklist"):
        o.add_argument(a)
    o.binary_location = chromium
    d = webdriver.Chrome(options=o, service=Service(driver_bin))
    out = {}
    try:
        rp.wait_scene(60)
        d.get(rp.url)
        time.sleep(5.0)  # the page and its Meshcat frame loaded
        m, panel = rp.machine, rp.panel
        ok, msg = panel.run_program("sphere")
        if not ok:
            raise RuntimeError(f"bench: the sphere program did not start: {msg}")
        time.sleep(1.0)
        pid = d.service.process.pid
        b0, c0 = _tree_cpu(pid), m.call_on_sim_thread(time.thread_time)
        s0, w0, load0 = m.snapshot().t, time.monotonic(), os.getloadavg()[0]
        time.sleep(duration)
        b1, c1 = _tree_cpu(pid), m.call_on_sim_thread(time.thread_time)
        s1, w1 = m.snapshot().t, time.monotonic()
        hz = d.find_element("id", "readout-hz").text
        out = {"browser_program_rtf": (s1 - s0) / (w1 - w0), "browser_cpu_per_wall_s": (b1 - b0) / (w1 - w0),
               "browser_program_sim_cpu_per_sim_s": (c1 - c0) / (s1 - s0),
               "browser_page_readout_hz": float(hz) if hz not in ("", "-") else float("nan"),
               "browser_load_before": load0, "browser_load_after": os.getloadavg()[0]}
    finally:
        d.quit()
        rp.close()
    return out


def benchmarks(duration: float = 6.0) -> dict:
    """The panel's figures (module docstring), flat for ``microcmm bench``."""
    from diagrams.panel import start_panel
    from diagrams.scenario import load_scenario

    fast = [  # tests/probing.py FAST_PROBING: less time per point
"job.approach_distance=1e-3", "job.approach_speed=2e-3", "job.retract_distance=1e-3"]
    out = {}
    for label, plant, view in (("kinematic", "kinematic", True), ("multibody", "multibody", True),
                               ("multibody_noview", "multibody", False)):
        rp = start_panel(load_scenario(None, overrides=fast), plant=plant, view=view, client_timeout=60.0)
        try:
            if view:
                rp.wait_scene(60)
            for case in ("idle", "jog", "program"):
                t_end = time.monotonic() + 60
                while rp.panel.busy_reason() and time.monotonic() < t_end:
                    time.sleep(0.1)
                for k, v in measure_case(rp, case, duration).items():
                    out[f"{label}_{case}_{k}"] = v
        finally:
            rp.close()
    out.update({f"multibody_{k}": v for k, v in browser_case().items()})
    return out


if __name__ == "__main__":
    print(json.dumps(benchmarks(), indent=2))
