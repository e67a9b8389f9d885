"""End to end: the measurement job through emulators backed by the simulated machine, in real time.

* the default sphere job (its first 9 points: the pole, the 22.5 and the first four of
  the 45 degree ring) through the emulators gives the same points
  and the same fitted radius as the pure simulation within the error model's uncertainty;
* every injected fault ends in a defined state: stages stopped, the cause named
  (device, port, what was received), the points measured before it on disk, and the
  next run resumes the job;
* ``microcmm emulate`` / ``hw`` / ``measure`` work against the emulators.

Devices are emulators on pseudo-terminals and a loopback RFC 2217 server; nothing
here touches a real device. About three minutes of real time in all.
"""
import csv
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from analysis import features as F
from diagrams.hardware_job import read_points_csv, run_hardware_job
from diagrams.scenario import load_scenario
from hw_interface.sim_backends import start_emulators


def scenario(n_points, *extra):
    return load_scenario(overrides=["plant=kinematic", f"job.n_points={n_points}", *extra])


from probing import FAST_PROBING  # noqa: E402 (tests/probing.py)


def fitted_radius(points, rb):
    return F.compensate_probe_radius(F.fit_sphere(points), rb).radius


def radius_sigma(points, covs, rb, h=1e-7):
    """Standard uncertainty of the fitted radius: the point covariances through the fit (linearised)."""
    r0 = fitted_radius(points, rb)
    var = 0.0
    for i in range(len(points)):
        J = np.zeros(3)
        for k in range(3):
            p = points.copy()
            p[i, k] += h
            J[k] = (fitted_radius(p, rb) - r0) / h
        var += J @ covs[i] @ J
    return float(np.sqrt(var))


# --------------------------------------------------------------------------
# Same result as the pure simulation
# --------------------------------------------------------------------------
def test_sphere_job_through_emulators_matches_simulation(tmp_path):
    from diagrams.job import run_job

    # 5 points in real time (about 13 s each): the point-by-point check is the strong one (sigma ~20 um per
    # axis); 5 points near the pole fit the radius only to ~260 um, so its check is the weak one here
    sc = scenario(5, *FAST_PROBING)
    sim = run_job(sc, out_dir=tmp_path / "sim")
    assert sim.ok, sim.fault
    with start_emulators(sc, backed_by_sim=True, homed=True) as emu:
        hw = run_hardware_job(sc, tmp_path / "hw", urls=emu.urls, truth=emu.truth)
    assert hw.ok, hw.fault
    assert hw.n_points == sim.n_points == 5
    assert hw.motors_stopped
    # Point by point: the difference is inside the combined predicted uncertainty.
    d = hw.measured - sim.measured
    sig = np.sqrt(np.einsum("nii->ni", hw.cov) + np.einsum("nii->ni", sim.cov))
    assert np.all(np.abs(d) < 4.0 * sig), (d * 1e6, sig * 1e6)
    # The emulated truth (sim. ports of the in-process emulators) agrees with the error model too.
    assert np.all(np.isfinite(hw.true))
    e = hw.measured - hw.true
    assert np.all(np.abs(e) < 5.0 * np.sqrt(np.einsum("nii->ni", hw.cov))), e * 1e6
    # Fitted radius: same within the propagated uncertainty of the two fits.
    rb = hw.report["stylus_ball_radius_mm"] * 1e-3
    s_hw, s_sim = radius_sigma(hw.measured, hw.cov, rb), radius_sigma(sim.measured, sim.cov, rb)
    dr = hw.fit.radius - sim.fit.radius
    print(f"\nfitted radius: emulated {hw.fit.radius * 1e3:.6f} mm, simulated {sim.fit.radius * 1e3:.6f} mm, "
          f"difference {dr * 1e6:+.2f} um; predicted sigma {s_hw * 1e6:.1f} / {s_sim * 1e6:.1f} um; "
          f"real time: rate {hw.report['hardware']['realtime']['achieved_rate']:.4f}, worst lateness "
          f"{hw.report['hardware']['realtime']['worst_lateness_s'] * 1e3:.1f} ms")
    assert abs(dr) < 3.0 * np.hypot(s_hw, s_sim)
    rt = hw.report["hardware"]["realtime"]
    assert rt["events"] > 0 and np.isfinite(rt["worst_lateness_s"])
    # The report is written like the simulation's, plus the hardware section.
    rep = json.loads((tmp_path / "hw" / "report.json").read_text())
    assert rep["plant"] == "hardware" and rep["hardware"]["emulated_truth"] is True
    assert (tmp_path / "hw" / "sphere.png").exists()


# --------------------------------------------------------------------------
# A dead device mid-job, then resume
# --------------------------------------------------------------------------
def test_dead_stage_mid_job_then_resume(tmp_path):
    sc = scenario(2, *FAST_PROBING)  # the fault after point 1, the resume measures point 2
    out = tmp_path / "job"
    with start_emulators(sc, backed_by_sim=True, homed=True) as emu:
        injected = {}

        def progress(t, status):
            if status.n_recorded >= 1 and not injected and status.mode in ("RETRACT", "TRANSIT"):
                injected["wall"] = time.monotonic()
                emu.inject("zaber2:mute")

        res = run_hardware_job(sc, out, urls=emu.urls, truth=emu.truth, progress=progress)
        assert injected, f"the fault was never injected: {res.mode} {res.fault}"
        assert not res.ok and res.mode == "FAULT"
        cause = res.report["hardware"]["cause"]
        assert "stage b (Zaber device 2)" in cause and emu.urls["motors"] in cause and "did not answer" in cause
        assert "last bytes on port" in cause and "cause:" in res.fault
        detected = res.report["hardware"]["all_faults"]
        assert len(detected) >= 1
        # The stages that answer are idle; the dead one is flagged as not answering, and "stopped" is
        # not claimed for it (only a stage that confirmed it counts as stopped).
        final = res.report["hardware"]["stages_final"]
        assert final["b"]["answering"] is False
        assert final["a"]["idle"] and final["c"]["idle"]
        assert not res.motors_stopped and res.report["hardware"]["stages_unconfirmed"] == ["b"]
        assert "NOT confirmed for stage(s) b" in (out / "report.txt").read_text()
        # The point measured before the fault is on disk.
        rows = read_points_csv(out / "points.csv")
        assert [r["point"] for r in rows] == ["1"]
        first = rows[0]
        assert "cause: motors: stage b" in (out / "report.txt").read_text()
        # The device answers again: the next run resumes with point 2.
        emu.clear_faults()
        res2 = run_hardware_job(sc, out, urls=emu.urls, truth=emu.truth, resume=True)
    assert res2.ok, res2.fault
    rows = read_points_csv(out / "points.csv")
    assert [r["point"] for r in rows] == ["1", "2"]
    assert rows[0] == first  # kept as it was
    assert res2.report["hardware"]["resumed_from_point"] == 2 and res2.n_points == 2
    assert not (out / "points.csv.resume").exists()


# --------------------------------------------------------------------------
# Each injected fault ends in a defined state
# --------------------------------------------------------------------------
FAULTS = [
    # (spec, when: "start" or seconds of job time, expected text in result.fault, device named as the cause)
    ("laser2:mute", 1.0, "laser b", "lasers"),
    ("zaber3:error=255", 1.0, "replied error 255", "motors"),
    ("zaber1:stall_after_mm=0.2", "start", "stage a (Zaber device 1)", "motors"),
    ("laser1:no_target", 1.0, "laser a out of range: status 16370 (no object)", None),
    ("probe:spurious_at=0.0,spurious_ms=30", 1.0, "unexpected probe trigger", None),
]


@pytest.mark.parametrize("spec,when,text,device", FAULTS, ids=[f[0] for f in FAULTS])
def test_injected_fault_ends_in_a_defined_state(tmp_path, spec, when, text, device):
    sc = scenario(1)
    out = tmp_path / "job"
    with start_emulators(sc, backed_by_sim=True, homed=True,
                         faults=spec if when == "start" else None) as emu:
        injected = {}

        def progress(t, status):
            if when != "start" and not injected and t >= when:
                injected["wall"] = time.monotonic()
                emu.inject(spec)

        res = run_hardware_job(sc, out, urls=emu.urls, truth=emu.truth, progress=progress)
    assert not res.ok and res.mode == "FAULT", (res.mode, res.fault)
    assert text in res.fault, res.fault
    hw = res.report["hardware"]
    if spec == "zaber3:error=255":  # stage c answers every request with an error: it cannot confirm a stop
        assert not res.motors_stopped and hw["stages_unconfirmed"] == ["c"], hw["stages_final"]
    else:
        assert res.motors_stopped, hw["stages_final"]
    assert (out / "points.csv").exists() and (out / "report.txt").exists()
    if device is not None:  # a driver fault: the cause names the device, its port and what was received
        assert hw["cause"].startswith(device + ":") and "on /dev/pts/" in hw["cause"]
    print(f"\n{spec}: {res.fault}")


def test_detection_time_of_dead_devices_in_the_job(tmp_path):
    """A device that stops answering mid-job is detected within 0.5 s (stage and laser)."""
    sc = scenario(1)
    for spec, device in (("zaber1:mute", "motors"), ("laser3:mute", "lasers")):
        with start_emulators(sc, backed_by_sim=True, homed=True) as emu:
            injected = {}

            def progress(t, status, injected=injected, emu=emu, spec=spec):
                if not injected and t >= 1.5:
                    injected["wall"] = time.monotonic()
                    emu.inject(spec)

            res = run_hardware_job(sc, tmp_path / spec.replace(":", "_"), urls=emu.urls, truth=emu.truth, progress=progress)
        hw = res.report["hardware"]
        assert injected and hw["cause"].startswith(device + ":"), res.fault
        dt = hw["cause_detected_monotonic_s"] - injected["wall"]
        print(f"\n{spec}: detected after {dt * 1e3:.0f} ms: {hw['cause']}")
        assert dt < 0.5, f"{spec}: detected after {dt:.3f} s"
        assert not res.ok
        if device == "motors":  # the dead stage cannot confirm that it stopped: named, not assumed
            assert not res.motors_stopped and hw["stages_unconfirmed"] == ["a"], hw["stages_final"]
        else:
            assert res.motors_stopped


# --------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------
def test_cli_emulate_hw_and_measure(tmp_path, capsys):
    from diagrams.cli import main

    proc = subprocess.Popen([sys.executable, "-m", "diagrams.cli", "emulate", "--backed-by-sim", "--homed", "--json",
                             "--duration", "60"], stdout=subprocess.PIPE, text=True)
    try:
        urls = json.loads(proc.stdout.readline())["urls"]
        dev = ["--motors", urls["motors"], "--lasers", urls["laser_a"], urls["laser_b"], urls["laser_c"],
               "--probe", urls["probe"]]
        assert main(["hw", *dev, "status"]) == 0
        text = capsys.readouterr().out
        assert "stages (" in text and "tip from the stage heights" in text and "seated" in text
        assert main(["hw", *dev, "move", "--stage", "b", "--by", "0.5"]) == 0
        assert "b: z 0.5000 mm" in capsys.readouterr().out
        assert main(["hw", "--lasers", urls["laser_a"], urls["laser_b"], urls["laser_c"], "read",
                     "--samples", "30"]) == 0
        assert "mean of 30 samples" in capsys.readouterr().out
        assert main(["hw", *dev, "move", "--stage", "a", "--to", "500"]) == 2  # outside the travel
        assert main(["hw", "--lasers", urls["laser_a"], urls["laser_b"], urls["laser_c"], "home"]) == 2
    finally:
        proc.terminate()
        proc.wait(10)
    assert main(["measure", "--out", str(tmp_path / "x")]) == 2  # --hardware is required
    # emulated stages power up as real ones do: not homed, so measure refuses before anything moves
    rc = main(["measure", "--hardware", "--emulate", "--set", "plant=kinematic", "--set", "job.n_points=1",
               "--out", str(tmp_path / "unhomed"), "--quiet"])
    assert rc == 1 and "not homed" in capsys.readouterr().err
    out = tmp_path / "m"
    rc = main(["measure", "--hardware", "--emulate", "--emulate-homed", "--set", "plant=kinematic",
               "--set", "job.n_points=1", "--out", str(out), "--quiet"])
    assert rc == 0
    with (out / "points.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 1
    assert "hardware:" in (out / "report.txt").read_text()
