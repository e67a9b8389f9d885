"""The I++ DME server on the hardware station, through emulators backed by the simulation, in real time.

``SimMachine(hardware=True)`` runs the job diagram with the hardware station (diagrams/hardware_station.py)
against the sim-backed Zaber / optoNCDT / probe-line emulators (hw_interface/sim_backends.py); a client
measures the reference sphere by PtMeas and the fitted sphere agrees with ``microcmm run sphere`` on the
twin. On the hardware station a point takes about 16 s of real time (the twin: 11 s), so the test measures
the program's 9-point pattern (the pole and the 22.5 and 45 degree rings: ``n_points: 9``) on both sides,
with faster probing than the default job (approach 1 mm at 2 mm/s, retract 1 mm): about 2.5 minutes of
real time. (The 25-point session was run once: see the closing note of issue 13.) The twin's program run
is tests/conftest.py's ``ipp_sphere_reference``, shared with tests/test_ippdme_session.py; besides the fits,
each ball centre is compared with the twin's within the two points' predicted covariances.
"""
from __future__ import annotations

import numpy as np

from analysis import fits as FT


def test_sphere_by_ptmeas_on_the_hardware_station_matches_program_run(monkeypatch, ipp_sphere_reference):
    from diagrams.ippdme.replay import measure_points, open_session
    from diagrams.ippdme.server import DmeServer
    from diagrams.live_machine import SimMachine
    from diagrams.program import plan_features
    from diagrams.program_run import scenario_with_part
    from hw_interface.sim_backends import start_emulators

    # Liveness bounds for a shared, loaded test machine: the emulators are threads of this process, and
    # with other jobs on both cores (load average 20) a 0.2 s Zaber reply deadline and a 1 s silent laser stream
    # were seen at random (DeviceTimeout, StaleStream: the emulator threads starved, not the protocol).
    _liveness(monkeypatch, 2.0)
    # the twin's program run: tests/conftest.py (shared with tests/test_ippdme_session.py; faster probing
    # than the default job, the pattern's first N points, the kinematic plant)
    program, sc, ref = ipp_sphere_reference
    N_POINTS = program.features[0].n_points
    rb = ref.features[0].fit
    scp = scenario_with_part(sc, program)
    with start_emulators(scp, backed_by_sim=True, homed=True) as emu:  # stages homed earlier (the session Homes too)
        m = SimMachine(scp, hardware=True, urls=emu.urls, truth=emu.truth).start()
        try:
            assert m.machine is not None and m.snapshot().mode in ("INIT", "IDLE")
            srv = DmeServer(m, host="127.0.0.1", port=0).start()
            try:
                centre = np.asarray(m.machine.envelope_centre, float)
                plan = plan_features(program, float(m.machine.probe.stylus_ball_radius))[0]
                c, _ = open_session(srv.address[:2], "00001 StartSession()")
                try:
                    try:
                        got = measure_points(c, (plan.surface - centre) * 1e3, plan.normals, timeout=600.0)
                    except RuntimeError as e:  # name the device's cause, if any
                        raise AssertionError(f"{e}; hardware: {m.snapshot().hardware_fault or 'no device fault'}")
                    c.transaction("09999 EndSession()")
                finally:
                    c.close()
            finally:
                srv.stop()
            t_sim = m.snapshot().t
            points = m.snapshot().points  # ball centres and their predicted covariances
        finally:
            m.stop()
        assert m.session is not None and m.session.cause is None, m.session.cause
        assert all(v.get("answering") and v.get("idle") for v in m.session.final.values()), m.session.final
    assert got.shape == (N_POINTS, 3) and len(points) == N_POINTS
    # Point by point (ball centres): the difference inside the two points' predicted uncertainty.
    fr = ref.features[0]
    d = np.array([p.tip for p in points]) - fr.measured
    sig_p = np.sqrt(np.einsum("nii->ni", np.array([p.cov for p in points])) + np.einsum("nii->ni", fr.cov))
    assert np.all(np.abs(d) < 4.0 * sig_p), (d * 1e6, sig_p * 1e6)
    fit = FT.fit_sphere(got * 1e-3 + centre)
    d_centre, d_radius = fit.point - rb.point, fit.radius - rb.radius
    sig = np.sqrt(np.diag(rb.covariance))
    print(f"\nI++ on the hardware station ({N_POINTS} points, emulated, {t_sim:.0f} s real time) vs program run on "
          f"the twin: centre "
          f"difference {np.round(d_centre * 1e6, 3)} um, radius difference {d_radius * 1e6:+.3f} um; program fit "
          f"sigma (x, y, z, r) {np.round(sig * 1e6, 3)} um")
    assert np.all(np.abs(d_centre) < 3.0 * np.sqrt(2.0) * sig[:3]), (d_centre, sig)
    assert abs(d_radius) < 3.0 * np.sqrt(2.0) * sig[3], (d_radius, sig)


def _liveness(monkeypatch, timeout_s: float):
    """Liveness bounds for a loaded test machine (the emulators are threads of this process): every
    adapter's reply / staleness deadline at ``timeout_s``. ``MakeHardwareStation`` passes the Zaber reply
    timeout explicitly (from the scenario), so it is forced here, not defaulted."""
    from diagrams import hardware_station
    from hw_interface.adapter_base import AdapterConfig

    def config(**kw):
        kw.update(zaber_reply_timeout_s=timeout_s, laser_stale_s=timeout_s, probe_stale_s=timeout_s)
        return AdapterConfig(**kw)

    monkeypatch.setattr(hardware_station, "AdapterConfig", config)


# (fault spec injected while a GoTo runs, I++ error number, words of its text); spec 1.4.3 section 8.2
MOVING_FAULTS = [
    ("zaber2:stall", 2502, ("Axis position error", "stage b stalled")),
    ("laser1:no_target", 2503, ("Scale read head failure", "laser a out of range")),
    ("zaber:mute", 503, ("Controller communications failure", "did not answer")),
]


def test_device_faults_over_ipp(monkeypatch):
    """Device faults on the hardware station (sim-backed emulators, real time) reach the client as I++
    errors with number, severity 3 and a readable text, the stages stopped: while a GoTo runs (a stalled
    stage, a laser without a target, a chain that stops answering: within its reply timeout, not the
    server's 900 s motion timeout), and while idle (a laser without a target: an E0000 error). Once the
    device works again, ClearAllErrors clears its latched fault and the machine moves again in the same
    session. One fresh server and machine per fault on the same emulators."""
    import time

    from diagrams.ippdme import protocol as P
    from diagrams.ippdme.replay import open_session
    from diagrams.ippdme.server import DmeServer, DmeSession
    from diagrams.live_machine import SimMachine
    from diagrams.scenario import load_scenario
    from hw_interface.sim_backends import start_emulators

    reply_timeout = 3.0  # [s] every adapter's deadline (a loaded machine starves the emulator threads)
    _liveness(monkeypatch, reply_timeout)
    sc = load_scenario(None, overrides=["components.ideal=true", "plant=kinematic"])
    # a silent device: its deadline + the stage poll period (0.1 s) + the server's grace for a device fault
    # the executor has not ended + two 0.05 s simulator chunks, on the real-time clock
    silent_bound = reply_timeout + 0.1 + DmeSession.DEVICE_FAULT_GRACE + 0.1

    def stopped(m):
        """The stages at rest: every stage status idle or stalled, and the true tip still over 0.3 s."""
        end = time.monotonic() + 3.0  # a stop from 4 mm/s at 50 mm/s^2 takes 0.08 s, + poll periods
        while np.any(~np.isin(m.snapshot().stage_status, (0.0, 13.0))) and time.monotonic() < end:
            time.sleep(0.02)
        p0 = m.snapshot().true_tip
        time.sleep(0.3)
        return np.linalg.norm(m.snapshot().true_tip - p0) < 1e-7

    with start_emulators(sc, backed_by_sim=True, homed=True) as emu:  # homed earlier in this power cycle
        for spec, code, words in MOVING_FAULTS + [("laser2:no_target", None, ("Scale read head failure",
                                                                                 "laser b out of range"))]:
            emu.clear_faults()
            m = SimMachine(sc, hardware=True, urls=emu.urls, truth=emu.truth).start()
            srv = DmeServer(m, host="127.0.0.1", port=0).start()
            try:
                c, _ = open_session(srv.address[:2], "00001 StartSession()")
                try:
                    assert c.transaction("00002 Home()", 120)[-1] == "00002 %"
                    assert c.transaction("00003 GoTo(X(-12), Y(0), Z(20))", 120)[-1] == "00003 %"
                    if code is not None:  # while a GoTo runs
                        c.send("00004 GoTo(X(12), Y(0), Z(20))")
                        end = time.monotonic() + 30
                        while m.snapshot().mode != "TRANSIT":
                            assert time.monotonic() < end
                            time.sleep(0.01)
                        time.sleep(0.3)
                        emu.inject(spec)
                        t0 = time.monotonic()
                        c.wait(lambda ls: "00004 %" in ls, 60.0)
                        waited = time.monotonic() - t0
                        errs = [P.parse_error(r[8:]) for r in c.lines if r.startswith("00004 !")]
                        if code == 503:
                            assert waited < silent_bound, (waited, silent_bound)
                    else:  # at rest: an unsolicited error
                        emu.inject(spec)
                        c.wait(lambda ls: any(x.startswith("E0000 !") for x in ls), 30.0)
                        errs = [P.parse_error(r[8:]) for r in c.lines if r.startswith("E0000 !")]
                        code = 2503
                    assert len(errs) == 1, c.lines[-6:]
                    sev, num, _, text = errs[0]
                    assert (num, sev) == (code, 3), (spec, errs[0])
                    assert all(w in text for w in words), (spec, text)
                    assert stopped(m), spec
                    assert c.transaction("E0005 GetErrStatusE()")[1] == "E0005 # ErrStatus(1)"
                    # commands after it: 0514 until ClearAllErrors
                    r = c.transaction("00006 GoTo(X(0), Y(0), Z(20))")
                    assert [e[1] for e in (P.parse_error(x[8:]) for x in r if x[6] == "!")] == [514], r
                    assert stopped(m)
                    # the device works again: ClearAllErrors, then the same session moves again
                    emu.clear_faults()
                    time.sleep(0.5)
                    assert c.transaction("00007 ClearAllErrors()", 60)[-1] == "00007 %"
                    r = c.transaction("00008 GoTo(X(0), Y(0), Z(20))", 120)
                    assert r[-1] == "00008 %" and not any(x[6] == "!" for x in r), (spec, r)
                    assert m.snapshot().hardware_fault == "" and m.snapshot().mode == "IDLE", spec
                finally:
                    c.close()
            finally:
                srv.stop()
                m.stop()
