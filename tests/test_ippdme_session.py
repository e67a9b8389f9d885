"""I++ DME sessions against the twin: the reference sphere by PtMeas against ``microcmm run sphere``,
GoToPar.Speed driving the executor's transit speed, AbortE, and clients that misbehave.

Kinematic plant throughout, as fast as possible. The sphere comparison runs with the
scenario's error sources on (same seed both ways); the others with ideal components.
"""
from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from analysis import fits as FT
from diagrams.ippdme import protocol as P
from diagrams.ippdme.replay import Client, measure_points, open_session, reply_values, twin_server
from diagrams.scenario import load_scenario


def _errors(replies):
    return [P.parse_error(r[8:]) for r in replies if r[6] == "!"]


def _here(c, tag):
    return np.array([reply_values(r[8:])[k] for r in c.transaction(f"{tag} Get(X(), Y(), Z())") if r[6] == "#"
                     for k in "XYZ"])


# --------------------------------------------------------------------------
# The reference sphere: the program's first 9 points by PtMeas through the server against the program run
# --------------------------------------------------------------------------
def test_sphere_by_ptmeas_matches_program_run(ipp_sphere_reference):
    """The program run (tests/conftest.py ``ipp_sphere_reference``: kinematic twin, error sources on, the
    scenario's seed, faster probing than the default job, the pattern's first 9 points: the pole, the 22.5
    and the first four of the 45 degree ring) against the same points by PtMeas through the server on a
    second twin: the two fits agree within the 9-point fit's uncertainty, and each point within the two
    points' predicted uncertainty (the 25-point session took three times as long for the same claim)."""
    from diagrams.live_machine import SimMachine
    from diagrams.ippdme.server import DmeServer
    from diagrams.program import plan_features
    from diagrams.program_run import scenario_with_part

    program, sc, ref = ipp_sphere_reference
    n_points = program.features[0].n_points
    fr = ref.features[0]
    rb = fr.fit  # surface fit of the program (ball radius compensated)

    m = SimMachine(scenario_with_part(sc, program), plant="kinematic", realtime=False).start()
    srv = DmeServer(m, host="127.0.0.1", port=0).start()
    try:
        centre = np.asarray(m.machine.envelope_centre, float)
        plan = plan_features(program, float(m.machine.probe.stylus_ball_radius))[0]
        c, _ = open_session(srv.address[:2], "00001 StartSession()")
        try:
            got = measure_points(c, (plan.surface - centre) * 1e3, plan.normals, timeout=900.0)
            assert c.transaction("09999 EndSession()")[-1] == "09999 %"
        finally:
            c.close()
        points = m.snapshot().points  # the server's twin: ball centres and their predicted covariances
    finally:
        srv.stop()
        m.stop()
    assert got.shape == (n_points, 3) and len(fr.measured) == n_points and len(points) == n_points
    # Point by point (ball centres): the difference inside the two points' predicted uncertainty.
    d = np.array([p.tip for p in points]) - fr.measured
    sig_p = np.sqrt(np.einsum("nii->ni", np.array([p.cov for p in points])) + np.einsum("nii->ni", fr.cov))
    assert np.all(np.abs(d) < 4.0 * sig_p), (d * 1e6, sig_p * 1e6)
    fit = FT.fit_sphere(got * 1e-3 + centre)  # the reported surface points, machine frame [m]
    d_centre = fit.point - rb.point
    d_radius = fit.radius - rb.radius
    sig = np.sqrt(np.diag(rb.covariance))  # the program fit's (x, y, z, r) from the points' covariances
    sig_res = np.sqrt(np.diag(rb.covariance_residual))
    u_diam = ref.evaluations[0].u  # task-specific u of the diameter
    true_r = program.part.workpieces[0].radius
    print(f"\nI++ sphere vs program run: centre difference {np.round(d_centre * 1e6, 3)} um, radius difference "
          f"{d_radius * 1e6:+.3f} um; program fit sigma (x, y, z, r) {np.round(sig * 1e6, 3)} um (point cov), "
          f"{np.round(sig_res * 1e6, 3)} um (residuals); task-specific u(diameter) {u_diam * 1e6:.3f} um; "
          f"radius errors vs true: I++ {(fit.radius - true_r) * 1e6:+.3f} um, program {(rb.radius - true_r) * 1e6:+.3f} um")
    # Two measurements of the same sphere: the difference within 3 sigma of the difference of two fits.
    assert np.all(np.abs(d_centre) < 3.0 * np.sqrt(2.0) * sig[:3]), (d_centre, sig)
    assert abs(d_radius) < 3.0 * np.sqrt(2.0) * sig[3], (d_radius, sig)
    # Both against the truth (the workpiece), within the same bound.
    assert abs(fit.radius - true_r) < 3.0 * sig[3] + 3.0 * u_diam / 2


# --------------------------------------------------------------------------
# One twin server (ideal components) for the rest
# --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def twin():
    srv, m = twin_server()
    yield srv, m
    srv.stop()
    m.stop()


def _wait_idle(m, timeout: float):
    """Until the machine is idle (the stages stopped), at most ``timeout`` s of wall time."""
    end = time.monotonic() + timeout
    while not m.snapshot().idle:
        assert time.monotonic() < end, m.snapshot().mode
        time.sleep(0.05)


def _session(srv):
    c, _ = open_session(srv.address[:2], "00001 StartSession()")
    assert c.transaction("00002 Home()")[-1] == "00002 %"
    return c


def test_goto_speed_drives_transit_time(twin):
    """Tool.GoToPar.Speed is the tip speed of the transit: half the speed, about twice the simulated time."""
    srv, m = twin
    c = _session(srv)
    try:
        r = c.transaction("00003 GetProp(Tool.GoToPar.Speed.Def(), Tool.GoToPar.Speed.Max())")
        dflt, vmax = [float(v.split("(")[1].rstrip(")")) for v in r[1][8:].split(", ")]
        assert dflt == vmax and vmax > 4.0  # as fast as the stages go: above the stage speed (the Jacobian)
        a, b = (-15.0, -5.0, 10.0), (15.0, 5.0, 10.0)  # 31.6 mm apart, above the sphere
        durations = {}
        for k, v in enumerate((3.0, 1.5)):
            c.transaction(f"0001{k} SetProp(Tool.GoToPar.Speed({vmax}))")  # back to a as fast as the stages go
            assert c.transaction(f"0002{k} GoTo(X({a[0]}), Y({a[1]}), Z({a[2]}))")[-1] == f"0002{k} %"
            assert not _errors(c.transaction(f"0005{k} SetProp(Tool.GoToPar.Speed({v}))"))
            n_ev = len(m.events())
            r = c.transaction(f"0003{k} GoTo(X({b[0]}), Y({b[1]}), Z({b[2]}))", 300.0)
            assert not _errors(r), r
            ev = [e for e in m.events()[n_ev:] if e.command == "GoTo"]
            t_run = next(e.t for e in ev if e.status == "running")
            t_done = next(e.t for e in ev if e.status == "done")
            durations[v] = t_done - t_run
            assert np.allclose(_here(c, f"0004{k}"), b, atol=1e-3)
        chord = np.linalg.norm(np.subtract(b, a))
        print(f"\nGoTo over {chord:.1f} mm: {durations[3.0]:.2f} s at 3 mm/s, {durations[1.5]:.2f} s at 1.5 mm/s "
              f"(ratio {durations[1.5] / durations[3.0]:.3f})")
        assert durations[3.0] >= chord / 3.0  # never faster than asked
        # T(v) = L / v + c with c >= 0 (the positioning after the transit does not slow with v): halving
        # the speed at most doubles the time (a window of 1.8-2.1 let a ratio above 2 pass)
        assert durations[1.5] / durations[3.0] <= 2.0 + 1e-9
        # closed form: T(v) = L / v + c (path L >= chord, c the positioning after it), so halving the speed
        # adds exactly L / 3 mm/s; a speed that did not reach the stages would add nothing
        added = durations[1.5] - durations[3.0]
        assert 0.95 * chord / 3.0 < added < 1.3 * chord / 3.0, added
        # Out of range: clamped with the warning 0504 (and the server's error state is not entered)
        r = c.transaction("00050 SetProp(Tool.GoToPar.Speed(500))")
        assert [e[:2] for e in _errors(r)] == [(1, 504)]
        assert c.transaction("E0051 GetErrStatusE()")[1] == "E0051 # ErrStatus(0)"
        c.transaction(f"00052 SetProp(Tool.GoToPar.Speed({vmax}))")
    finally:
        c.close()


def test_aborte_stops_the_stages_at_the_next_tick(twin):
    srv, m = twin
    c = _session(srv)
    try:
        c.transaction("00003 GoTo(X(-12), Y(0), Z(20))")
        n_ev = len(m.events())
        hist = []  # (t, stage heights, stage status, true tip) at every snapshot (each 0.05 s chunk)
        rec = lambda snap: hist.append((snap.t, np.array(snap.z_reported), np.array(snap.stage_status),
                                        np.array(snap.true_tip)))
        m.add_listener(rec)
        c.send("00004 GoTo(X(12), Y(0), Z(20))")
        end = time.monotonic() + 60
        while not any(e.command == "GoTo" and e.status == "running" for e in m.events()[n_ev:]):
            assert time.monotonic() < end
            time.sleep(0.01)
        time.sleep(0.2)
        c.send("E0005 AbortE()")
        ls = c.wait(lambda ls: "E0005 %" in ls, 30.0)
        goto = [x for x in ls if x.startswith("00004 ")]
        assert _errors(goto)[0][:2] == (2, 6)
        ev = m.events()[n_ev:]
        abort = [e for e in ev if e.command == "Abort"]
        failed = next(e for e in ev if e.command == "GoTo" and e.status == "failed")
        # The executor takes the Abort at a tick and fails the GoTo (stop held) at that same tick.
        assert abort[0].status == "queued" and failed.t == abort[0].t
        # The stop reaches the stages within one control period of the tick that took the Abort (the
        # executor's stop output at that tick; the stage model acts at its next update); from there a stage
        # decelerates at its acceleration a from at most v_max: each stands by t_abort + period + update +
        # v_max / a and travels at most v_max (period + update) + v_max^2 / (2 a) after t_abort. The
        # simulation advances only while busy: woken chunk by chunk here to see the stages stand.
        for _ in range(10):
            m.wake()
            time.sleep(0.05)
        m.remove_listener(rec)
        st, dev = m.machine.stage, m.scenario.devices.motors
        v, a = dev.speed or st.max_speed, dev.acceleration or st.max_acceleration  # [m/s], [m/s^2]
        period, upd = 1.0 / m.scenario.job.control_rate, dev.update_period
        t_a = abort[0].t
        t_stand = t_a + period + upd + v / a
        before = [h for h in hist if h[0] <= t_a + 1e-9]
        after = [h for h in hist if h[0] >= t_stand - 1e-9]
        assert len(before) >= 2 and len(after) >= 3, ([h[0] for h in hist], t_a, t_stand)
        assert np.any(before[-1][1] != before[-2][1])  # it was moving
        travel = v * (t_a - before[-1][0] + period + upd) + v * v / (2 * a)  # [m] from the last snapshot before
        assert np.all(np.abs(after[0][1] - before[-1][1]) <= travel + 1e-9), ((after[0][1] - before[-1][1]) * 1e6,
                                                                            travel * 1e6)
        for h in after:
            assert np.array_equal(h[1], after[0][1]), (h[0], (h[1] - after[0][1]) * 1e9)
            assert np.linalg.norm(h[3] - after[0][3]) < 1e-12, (h[0], h[3] - after[0][3])
            assert np.all(h[2] == 0.0), (h[0], h[2])
        s1 = m.snapshot()
        time.sleep(0.3)
        s2 = m.snapshot()
        assert s1.mode == "FAULT" and np.array_equal(s1.z_reported, s2.z_reported)  # the stages stand
        here = _here(c, "00006")
        assert np.linalg.norm(here - [12, 0, 20]) > 1.0  # stopped short of the target
        assert c.transaction("00007 ClearAllErrors()")[-1] == "00007 %"
    finally:
        c.close()


def test_dropped_client_stops_the_machine_and_frees_the_server(twin):
    srv, m = twin
    c = _session(srv)
    c.transaction("00003 GoTo(X(-12), Y(0), Z(20))")
    n_ev = len(m.events())
    c.send("00004 GoTo(X(12), Y(0), Z(20))")
    end = time.monotonic() + 60
    while not any(e.command == "GoTo" and e.status == "running" for e in m.events()[n_ev:]):
        assert time.monotonic() < end
        time.sleep(0.01)
    c.close()  # gone without EndSession (shutdown: the reader's makefile would keep the socket open)
    _wait_idle(m, 30.0)
    ev = m.events()[n_ev:]
    assert any(e.command == "Stop" and e.status == "done" for e in ev)
    assert any(e.command == "GoTo" and e.status == "failed" for e in ev)
    c2 = _session(srv)  # the next client gets the session
    try:
        assert np.linalg.norm(_here(c2, "00005") - [12, 0, 20]) > 1.0
    finally:
        c2.close()


def test_garbage_and_overlong_lines_leave_the_server_alive(twin):
    srv, m = twin
    c, _ = open_session(srv.address[:2], "00001 StartSession()")
    try:
        rng = np.random.default_rng(7)
        n0 = len(c.lines)
        for _ in range(20):  # random bytes, each ended by a line break
            junk = bytes(rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8)).replace(b"\n", b"")
            c.sock.sendall(junk + b"\r\n")
        c.sock.sendall(b"00010 GoTo(X(" + b"1" * (P.IPP_LINE_MAX + 10) + b"))\r\n")  # longer than the buffer
        r = c.transaction("00011 GetDMEVersion()")
        assert r == ["00011 &", '00011 # DMEVersion("1.4")', "00011 %"]
        got = c.lines[n0:]
        too_long = [x for x in got if x.startswith("E0000 ! Error(0, 0000,")]
        assert len(too_long) == 1  # one warning for the over-long line, and its tail is not parsed
        assert not any(x.startswith("00010 ") for x in got)
        assert all(x[:5] == "E0000" or x[:5].isdigit() or x[0] == "E" for x in got)
        assert c.transaction("00012 FooBar()")[1][8:].startswith("Error(3, 0507,")  # unknown command
        assert c.transaction("00013 ClearAllErrors()")[-1] == "00013 %"
        assert m.alive and m.snapshot().mode in ("IDLE", "FAULT")
    finally:
        c.close()


def test_client_that_never_reads_is_closed_and_the_machine_stopped(twin):
    srv, m = twin
    c = _session(srv)
    c.transaction("00003 GoTo(X(-12), Y(0), Z(20))")
    n_ev = len(m.events())
    # A raw socket that sends a long GoTo and then floods event commands without reading a reply.
    c.close()
    deadline = time.monotonic() + 10
    while True:  # the previous session may still be ending: retry the connect until served
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect(srv.address[:2])
        s.sendall(b"00001 StartSession()\r\n")
        time.sleep(0.3)
        s.setblocking(False)
        try:
            first = s.recv(4096)
        except BlockingIOError:
            first = b""
        s.setblocking(True)
        if b"00001 %" in first:
            break
        s.close()
        assert time.monotonic() < deadline
    s.sendall(b"00002 Home()\r\n00003 GoTo(X(12), Y(0), Z(20))\r\n")
    sent, broken = 0, False
    s.settimeout(20.0)
    line = b"E0004 GetErrStatusE()\r\n" * 100
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 60:
            s.sendall(line)
            sent += 100
    except OSError:  # the server closed us
        broken = True
    s.close()
    assert broken, f"the server kept taking lines ({sent} sent)"
    _wait_idle(m, 30.0)
    assert m.alive
    c2 = _session(srv)  # served again
    c2.close()


def _above_pole(m, height: float) -> np.ndarray:
    """The point ``height`` [m] above the reference sphere's pole, in I++ machine coordinates [mm]."""
    wp = m.scenario.workpieces[0]
    centre = np.asarray(m.machine.envelope_centre, float)
    return (np.asarray(wp.position, float) + (wp.radius + height) * np.array([0, 0, 1.0]) - centre) * 1e3


def test_ptmeas_without_surface_gives_1006_and_retracts(twin):
    srv, m = twin
    c = _session(srv)
    try:
        # 20 mm above the sphere's pole, approaching downward: nothing within Approach + Search (3 mm)
        p = _above_pole(m, 0.02)
        r = c.transaction(f"00003 PtMeas(X({p[0]:.6f}), Y({p[1]:.6f}), Z({p[2]:.6f}), IJK(0, 0, 1))", 120.0)
        errs = _errors(r)
        assert [e[:2] for e in errs] == [(2, 1006)] and "retracted" in errs[0][3], r
        rb = float(m.machine.probe.stylus_ball_radius) * 1e3
        approach = m.scenario.job.approach_distance * 1e3
        here = _here(c, "00004")
        assert np.allclose(here, p + [0, 0, rb + approach], atol=1e-3)  # back at the approach start
        assert m.snapshot().mode == "IDLE"
        assert c.transaction("00005 GoTo(Z(30))")[1][8:].startswith("Error(2, 0514,")  # until ClearAllErrors
        assert c.transaction("00006 ClearAllErrors()") == ["00006 &", "00006 %"]
    finally:
        c.close()


def test_set_motion_params_on_the_executor(twin):
    """SetMotionParams: per-stage speeds that move the tip along the chord at the speed; bad values refused."""
    from analysis import kinematics as K
    from systems import commands as C

    srv, m = twin
    ex = m.parts.controller  # the MeasurementExecutor (its pure helper only: the simulator thread owns the state)
    mach = m.machine
    z0 = np.asarray(mach.reference_heights, float)
    for dz, v in (((2e-3, -1e-3, 0.5e-3), 2e-3), ((10e-3, 10e-3, -10e-3), 9e-3), ((1e-3, 0.0, 0.0), 1e-3)):
        z1 = z0 + np.array(dz)
        sp = ex._stage_speeds(z0, z1, v)
        t_stage = np.abs(z1 - z0) / sp
        moving = np.abs(z1 - z0) > 0
        chord = np.linalg.norm(np.diff(K.forward(mach, np.array([z0, z1])).tip, axis=0))
        assert np.all(sp <= mach.stage.max_speed * (1 + 1e-12)) and np.all(sp > 0)
        assert np.allclose(t_stage[moving], t_stage[moving][0])  # the stages arrive together
        if np.max(np.abs(z1 - z0)) / mach.stage.max_speed < chord / v:  # the stages can follow
            assert t_stage[moving][0] == pytest.approx(chord / v)
        else:  # limited by the fastest stage at its maximum
            assert np.max(sp) == pytest.approx(mach.stage.max_speed)
    assert ex._stage_speeds(z0, z0, 1e-3) is not None and not np.any(ex._stage_speeds(z0, z0, 1e-3))
    for values, text in (((("transit_speed", -1.0),), "transit_speed = -1.0"),
                         ((("transit_speed", float("nan")),), "transit_speed = nan"),
                         ((("transit_accel", 1.0),), "transit_accel")):
        ev = m.wait(m.put(C.SetMotionParams(values=values)).id, 30)
        assert ev is not None and ev.status == C.FAILED and text in ev.reason, ev
    ev = m.wait(m.put(C.SetMotionParams(values=(("transit_speed", 0.0),))).id, 30)
    assert ev is not None and ev.status == C.DONE


def _first_session(srv, tag="00001"):
    """One connection, no retry: StartSession must be answered (not refused with E0000)."""
    c = Client(srv.address[:2])
    c.send(f"{tag} StartSession()")
    try:
        ls = c.wait(lambda ls: f"{tag} %" in ls or any(x.startswith("E0000 ") for x in ls), 10.0)
    except ConnectionError as e:
        c.close()
        raise AssertionError(f"refused: {e}") from None
    assert f"{tag} %" in ls and not any(x.startswith("E0000 ") for x in ls), ls
    return c


def test_reconnect_at_once_after_end_session_and_after_a_drop(twin):
    """CMM software reconnects right after EndSession (or after its connection broke): the server
    finishes the old session's teardown before it decides, so the new client is not refused."""
    srv, m = twin
    for k in range(5):
        c = _first_session(srv)
        assert c.transaction("00002 EndSession()")[-1] == "00002 %"
        c.close()
    for k in range(3):  # dropped mid-motion: the teardown stops the machine, then the next client gets in
        c = _first_session(srv)
        assert c.transaction("00002 Home()")[-1] == "00002 %"
        c.send("00003 GoTo(X(10), Y(5), Z(10))" if k % 2 == 0 else "00003 GoTo(X(-10), Y(-5), Z(15))")
        time.sleep(0.05)
        c.close()
    c = _first_session(srv)
    c.close()


def test_pending_commands_after_a_severe_error_are_aborted(twin):
    """Spec 1.4.3 section 6.2.5: after an error of severity >= 2 the server aborts all pending
    transactions: every command queued behind the failed one gets 0006 (after its %); ClearAllErrors
    (which the client may send in that state) is kept and runs."""
    srv, m = twin
    c = _session(srv)
    try:
        p = _above_pole(m, 0.02)
        n0 = len(c.lines)
        c.send(f"00003 PtMeas(X({p[0]:.6f}), Y({p[1]:.6f}), Z({p[2]:.6f}), IJK(0, 0, 1))")  # no surface: 1006
        for line in ("00004 Get(X(), Y(), Z())", "00005 GoTo(Z(30))", "00006 ClearAllErrors()",
                     "00007 IsHomed()"):
            c.send(line)
        ls = c.wait(lambda ls: "00007 %" in ls[n0:], 120.0)[n0:]
        assert [e[1] for e in _errors([x for x in ls if x.startswith("00003 ")])] == [1006]
        for tag in ("00004", "00005", "00007"):  # all pending at the error (IsHomed too: sent before it ran)
            mine = [x for x in ls if x.startswith(tag + " ")]
            assert [e[:2] for e in _errors(mine)] == [(2, 6)] and mine[-1] == f"{tag} %", mine
            assert ls.index(f"{tag} %") > ls.index("00003 %")
        assert [x for x in ls if x.startswith("00006 ")] == ["00006 &", "00006 %"]
        assert c.transaction("00008 IsHomed()") == ["00008 &", "00008 # IsHomed(1)", "00008 %"]
        assert _errors(c.transaction("00009 GoTo(Z(30))")) == []  # the error cleared by the kept ClearAllErrors
    finally:
        c.close()
