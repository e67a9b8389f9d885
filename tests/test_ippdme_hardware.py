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
    import functools

    from diagrams import hardware_station
    from hw_interface.adapter_base import AdapterConfig
    from diagrams.ippdme.replay import measure_points, open_session
    from diagrams.ippdme.server import DmeServer
    from diagrams.live_machine import SimMachine
    from diagrams.program import plan_features
    from diagrams.program_run import scenario_with_part
    from hw_interface.sim_backends import start_emulators

    # Liveness bounds for a shared, loaded test machine: the emulators are threads of this process, and
    # with other jobs on both cores (load average 20) a 0.2 s Zaber reply deadline and a 1 s silent laser stream
    # were seen at random (DeviceTimeout, StaleStream: the emulator threads starved, not the protocol).
    monkeypatch.setattr(hardware_station, "AdapterConfig", functools.partial(
        AdapterConfig, zaber_reply_timeout_s=2.0, laser_stale_s=2.0, probe_stale_s=2.0))
    # the twin's program run: tests/conftest.py (shared with tests/test_ippdme_session.py; faster probing
    # than the default job, the pattern's first N points, the kinematic plant)
    program, sc, ref = ipp_sphere_reference
    N_POINTS = program.features[0].n_points
    rb = ref.features[0].fit
    scp = scenario_with_part(sc, program)
    with start_emulators(scp, backed_by_sim=True) as emu:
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
