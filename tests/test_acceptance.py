"""The ISO 10360-style acceptance test: layout, evaluation against closed forms, diagram runs, CLI errors.

analysis/acceptance.py (layout, E0 and probing evaluation), diagrams/acceptance.py (the runs on the
twin's diagram), diagrams/cli/acceptance.py (``microcmm acceptance``).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from analysis import acceptance as A
from analysis import kinematics as K
from analysis.machine import load_machine

PRESETS = ("thesis_prototype", "recommended")


@pytest.fixture(scope="module", params=PRESETS)
def machine(request):
    return load_machine(request.param)


# ----------------------------------------------------------------------------- layout
def test_layout_counts_orientations_and_lengths(machine):
    lay = A.e0_layout(machine)
    assert len(lay) == 105 and len(lay.positions) == 7 and lay.repetitions == 3
    # 5 lengths x 3 repetitions per position
    for p in range(7):
        m = lay.position == p
        assert m.sum() == 15
        assert sorted(set(lay.length_index[m])) == [0, 1, 2, 3, 4]
        for k in range(5):
            assert sorted(lay.repetition[m & (lay.length_index == k)]) == [0, 1, 2]
    # the 4 space diagonals of the cube (up to sign) and 3 more
    dirs = np.array([g.direction for g in lay.positions])
    diag = [d for d in dirs if np.allclose(np.abs(d), 1 / math.sqrt(3))]
    signs = {tuple(np.sign(d * np.sign(d[2]))) for d in diag}
    assert len(diag) == 4 and len(signs) == 4
    # the longest length of a space diagonal is at least 66 % of the envelope's space diagonal
    space_diag = machine.envelope_size * math.sqrt(3)
    for g in lay.positions:
        if np.allclose(np.abs(g.direction), 1 / math.sqrt(3)):
            assert g.lengths.max() >= 0.66 * space_diag
        # and of each line through the envelope along its direction
        assert g.lengths.max() >= 0.66 * A.line_length(machine, g.direction)
        assert np.all(np.diff(g.lengths) > 0)


def test_layout_geometry_is_bidirectional_on_the_gauge(machine):
    lay = A.e0_layout(machine)
    rb = machine.probe.stylus_ball_radius
    C, D = lay.contacts, lay.directions
    for j in range(len(lay)):
        g = lay.positions[lay.position[j]]
        k = lay.length_index[j]
        s0, sk = g.sphere_centres[0], g.sphere_centres[k + 1]
        # each contact ball centre is R + r from its sphere's centre, at the sphere's outer pole
        assert np.linalg.norm(C[j, 0] - s0) == pytest.approx(g.sphere_radius + rb, abs=1e-12)
        assert np.linalg.norm(C[j, 1] - sk) == pytest.approx(g.sphere_radius + rb, abs=1e-12)
        # opposite approach directions along the gauge axis
        np.testing.assert_allclose(D[j, 0], g.direction, atol=1e-15)
        np.testing.assert_allclose(D[j, 1], -g.direction, atol=1e-15)
        # the calibrated length is the distance of the two surface points (ball centre + r along the approach)
        s_a, s_b = C[j, 0] + rb * D[j, 0], C[j, 1] + rb * D[j, 1]
        assert np.linalg.norm(s_b - s_a) == pytest.approx(lay.length[j], abs=1e-12)


def test_layout_points_inside_envelope_and_reachable(machine):
    lay = A.e0_layout(machine)
    c0, half = np.asarray(machine.envelope_centre), 0.5 * machine.envelope_size
    T, Dt = lay.touch_contacts, lay.touch_directions
    assert np.all(np.abs(T - c0) <= half + 1e-12)
    for P in (T - 2e-3 * Dt, T, T + 1e-3 * Dt):  # approach start, contact, overrun end
        reach = K.reachability(machine, K.inverse(machine, P))
        assert reach.reachable.all()
    # the spheres do not overlap and the shank and ball clear the gauge at every contact
    for g in lay.positions:
        d = np.linalg.norm(np.diff(g.sphere_centres, axis=0), axis=1)
        assert np.all(d > 2 * g.sphere_radius)
    assert A.layout_problems(machine, lay) == []


def test_layout_refuses_a_length_that_does_not_fit(machine):
    with pytest.raises(ValueError, match=r"E0 length 120 mm does not fit the work envelope along axis_x"):
        A.e0_layout(machine, lengths=[0.02, 0.04, 0.06, 0.08, 0.12])
    with pytest.raises(ValueError, match="give 5 lengths"):
        A.e0_layout(machine, lengths=[0.02, 0.04])


def test_independent_layout_touches_both_ends_of_every_length(machine):
    lay = A.e0_layout(machine, shared_start=False)
    assert len(lay) == 105 and len(lay.touch_contacts) == 210
    assert len(np.unique(lay.ends)) == 210
    shared = A.e0_layout(machine)
    assert len(shared.touch_contacts) == 7 * 3 * 6  # one sphere-0 touch and 5 far touches per repetition


# ----------------------------------------------------------------------------- E0 evaluation
def _scaled(centre, k):
    c0 = np.asarray(centre, float)
    return lambda c, d: c0 + (1.0 + k) * (np.asarray(c) - c0)


def test_scale_error_gives_kL_exactly(machine):
    k = 2e-5  # 20 um/m
    lay0 = A.e0_layout(machine, ball_radius=0.0)  # a point probe: E = k L
    r0 = A.run_e0(lay0, _scaled(machine.envelope_centre, k), A.MPE(1.0, 100.0), align=False)
    np.testing.assert_allclose(r0.error, k * lay0.length, rtol=0, atol=1e-15)
    # MPE = 1 + L/100 um: 0.02 L <= 1 + 0.01 L exactly where L <= 100 mm
    want = ["pass" if L * 1e3 <= 100.0 else "fail" for L in lay0.length]
    assert r0.verdict == want and r0.overall == "fail"
    # with the ball: the ball-centre distance L + 2r scales, the compensation does not
    lay = A.e0_layout(machine)
    r = A.run_e0(lay, _scaled(machine.envelope_centre, k), A.MPE(1.0, 100.0), align=False)
    np.testing.assert_allclose(r.error, k * (lay.length + 2 * lay.ball_radius), rtol=0, atol=1e-15)
    assert r.max_abs_error == pytest.approx(k * (lay.length.max() + 2 * lay.ball_radius), rel=1e-9)


def test_exact_machine_passes_and_uncertainty_gives_undecided(machine):
    lay = A.e0_layout(machine)
    r = A.run_e0(lay, lambda c, d: np.asarray(c), A.MPE(0.5, 1000.0), align=False)
    assert np.max(np.abs(r.error)) < 1e-15 and r.passed and r.overall == "pass"
    # a constant +0.4 um error on each length against MPE 0.5 + L/1000 um with u = 0.1 um (U = 0.2 um)
    e = np.zeros((len(lay), 2, 3))
    e[:, 1] = 0.4e-6 * (-lay.directions[:, 1])  # the far end moved outwards by 0.4 um
    res = A.evaluate_e0(lay, lay.contacts + e, A.MPE(0.5, 1000.0), u=0.1e-6)
    np.testing.assert_allclose(res.error, 0.4e-6, atol=1e-12)
    lim = 0.5 + lay.length * 1e3 / 1000.0
    want = ["pass" if 0.4 + 0.2 <= x else "undecided" for x in lim]
    assert res.verdict == want


class AffineMachine:
    """A machine that reports f(x) = c0 + (1 + k)(x - c0) + offset for the true ball centre x, and so
    stands at f^-1(command); a touch runs along the commanded direction until the true ball meets a
    true sphere of the gauge (the layout's geometry is the truth)."""

    def __init__(self, layout, p, centre, k=0.0, offset=(0.0, 0.0, 0.0)):
        self.g, self.rb = layout.positions[p], layout.ball_radius
        self.c0, self.k, self.o = np.asarray(centre, float), float(k), np.asarray(offset, float)

    def f(self, x):
        return self.c0 + (1 + self.k) * (x - self.c0) + self.o

    def f_inv(self, y):
        return self.c0 + (y - self.o - self.c0) / (1 + self.k)

    def __call__(self, c, d):
        rr = self.g.sphere_radius + self.rb
        out = []
        for ci, di in zip(np.asarray(c, float), np.asarray(d, float)):
            q = self.f_inv(ci - 2e-3 * di)  # the approach start, where the machine really is
            best = np.inf
            for s in self.g.sphere_centres:  # the first true sphere along the approach
                b = (q - s) @ di
                disc = b * b - ((q - s) @ (q - s) - rr * rr)
                if disc >= 0 and -b - math.sqrt(disc) >= 0:
                    best = min(best, -b - math.sqrt(disc))
            out.append(self.f(q + best * di) if np.isfinite(best) else np.full(3, np.nan))
        return np.array(out)


def _run_affine(machine, k=0.0, offset=(0.0, 0.0, 0.0), align=True):
    errors, layouts = [], []
    for name in A.ORIENTATIONS:
        lay = A.e0_layout(machine, repetitions=1, orientations=[name])
        errors.append(A.run_e0(lay, AffineMachine(lay, 0, machine.envelope_centre, k, offset), A.MPE(5.0, 100.0),
                               align=align).error)
        layouts.append(lay)
    return errors, layouts


def test_alignment_removes_an_offset_and_keeps_the_scale_error(machine):
    """Against a physical (affine) machine: the gauge located first, a 0.4 mm offset leaves E = 0 and a
    scale error k gives E = k (L + 2 r) exactly; without the location the offset's component e across the
    gauge makes each end touch off its pole: E = -2 (R + r)(1 - sqrt(1 - e^2/(R + r)^2)), second order."""
    off = np.array([300e-6, -200e-6, 150e-6])
    errs, lays = _run_affine(machine, offset=off)
    for e in errs:
        np.testing.assert_allclose(e, 0.0, atol=1e-12)
    k = 2e-5
    errs, lays = _run_affine(machine, k=k, offset=off)
    for e, lay in zip(errs, lays):
        np.testing.assert_allclose(e, k * (lay.length + 2 * lay.ball_radius), rtol=0, atol=1e-12)
    errs, lays = _run_affine(machine, offset=off, align=False)
    for e, lay in zip(errs, lays):
        u = lay.positions[0].direction
        e_perp = np.linalg.norm(off - (off @ u) * u)
        rr = lay.positions[0].sphere_radius + lay.ball_radius
        want = -2.0 * rr * (1.0 - math.sqrt(1.0 - (e_perp / rr) ** 2))
        np.testing.assert_allclose(e, want, rtol=0, atol=1e-12)
        assert abs(want) == pytest.approx(e_perp ** 2 / rr, rel=0.02)  # 2 x e^2 / (2 (R + r))
        assert abs(want) > 1e-6


def test_mpe_parse():
    assert A.parse_mpe("5,100") == A.MPE(5.0, 100.0)
    assert A.MPE(2.0, 250.0).limit(0.1) == pytest.approx(2.4e-6)
    for bad, what in (("2", "give A,K"), ("a,b", "must be numbers"), ("5,-100", "K = -100"), ("-1,100", "A = -1"),
                      ("5,0", "K = 0"), ("5,inf", "K = inf")):
        with pytest.raises(ValueError, match=what):
            A.parse_mpe(bad)


# ----------------------------------------------------------------------------- probing form and size
def test_probing_perfect_sphere_and_lobed_pattern():
    c, R, rb = np.array([0.0022, 0.0001, -0.33]), 0.0125, 0.002
    pts, d = A.probing_pattern(c, R, rb)
    assert pts.shape == (25, 3) and np.all(d[:, 2] <= 1e-12)  # the upper hemisphere: no touch from below
    p = A.probing_form_size(pts, 2 * R, rb)
    assert p.p_form < 1e-12 and abs(p.p_size) < 1e-12
    # a lobed pattern: radial deviations orthogonal to the LS sphere's parameters (centre, radius),
    # so the fit does not move and P_FORM is their peak-to-valley; plus a radius change for P_SIZE
    n = -d
    az = np.arctan2(n[:, 1], n[:, 0])
    v = np.cos(3 * az) * (1 - n[:, 2] ** 2) + 0.3 * n[:, 2] ** 2
    B = np.column_stack([np.ones(25), n])
    v = v - B @ np.linalg.lstsq(B, v, rcond=None)[0]
    dev = 1.5e-6 * v / np.ptp(v)  # 1.5 um peak to valley
    grow = 0.7e-6
    q = c + (R + rb + grow + dev)[:, None] * n
    p = A.probing_form_size(q, 2 * R, rb)
    assert p.p_form == pytest.approx(1.5e-6, abs=1e-11)
    assert p.p_size == pytest.approx(2 * grow, abs=1e-11)


# ----------------------------------------------------------------------------- on the diagram
def _scenario(*overrides):
    from diagrams.scenario import load_scenario

    return load_scenario(overrides=["plant=kinematic", *overrides])


def test_diagram_run_ideal_components_errors_below_0_1_um(tmp_path):
    """One orientation (a space diagonal), one repetition, ideal components, kinematic plant (the gauge
    is where it nominally is, so its location is skipped here: test_diagram_run_as_built... runs it)."""
    from diagrams.acceptance import run_acceptance

    sc = _scenario("components.ideal=true")
    lengths = [0.012, 0.024, 0.036, 0.048, 0.060]  # short ones: the test's time is the transits'
    res = run_acceptance(sc, A.MPE(0.5, 1000.0), tmp_path / "acc", lengths=lengths, repetitions=1,
                         orientations=["diagonal_mmp"], probing=False, align=False)
    assert res.ok and res.e0.measured_ok.all() and len(res.e0.error) == 5
    assert res.e0.max_abs_error < 0.1e-6
    assert res.e0.passed
    # the true ball centres give the calibrated lengths too (the gauge is the truth)
    assert np.max(np.abs(res.e0_true - res.e0.layout.length)) < 0.1e-6
    out = res.out_dir
    for f in ("manifest.json", "e0.csv", "report.json", "report.txt", "e0.png", "e0_diagonal_mmp/points.csv"):
        assert (out / f).exists(), f
    rows = (out / "e0.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 5 and all(r.split(",")[12] == "pass" for r in rows[1:])
    # every touch was written as measured
    assert len((out / "e0_diagonal_mmp" / "points.csv").read_text().strip().splitlines()) == 1 + 6
    # a second test into the same folder never writes into it (the measured points are kept)
    from diagrams.acceptance import _fresh_out

    assert _fresh_out(out)[0] == out.with_name("acc.2")


def test_diagram_run_as_built_twin_points_err_by_hundreds_of_um_lengths_fail_mpe(tmp_path):
    """As built (Table 6), nominal preset, gauge located first: the points err by hundreds of um, the
    130 mm length of a space diagonal by about 20 um (most of the twin's error is common to both ends),
    failing a tight MPE; the true ball centres give the gauge's length (the touches are on the poles)."""
    from diagrams.acceptance import gauge_workpieces, measure_run, scenario_with

    sc = _scenario("as_built.budget=table6", "components.ideal=true")
    m = load_machine(sc.machine)
    lay = A.e0_layout(m, repetitions=1, orientations=["diagonal_mpp"])
    j = int(np.flatnonzero(lay.length_index == 4)[0])  # the 130 mm length
    t_all = lay.touches_of(0)
    pick = [int(np.flatnonzero(t_all == t)[0]) for t in lay.ends[j]]
    ca, da = A.alignment_touches(lay, 0)

    def follow(ma):
        c, d = A.aligned_touches(lay, 0, ma)
        return c[pick], d[pick]

    run = measure_run(scenario_with(sc, gauge_workpieces(lay.positions[0])), "e0_diagonal_mpp", ca, da,
                      tmp_path / "run", follow=follow)
    assert run.ok and run.n_first == 10
    assert np.min(np.linalg.norm(run.measured - run.true, axis=1)) > 100e-6  # hundreds of um per point
    _, d2, m2, t2 = run.phase(1)
    mt, tt, dt = (np.full((len(lay.touch_contacts), 3), np.nan) for _ in range(3))
    mt[lay.ends[j]], tt[lay.ends[j]], dt[lay.ends[j]] = m2, t2, d2
    res = A.evaluate_e0(lay, lay.centres(mt), A.MPE(5.0, 100.0), directions=dt[lay.ends])
    e = res.error[j]
    assert 10e-6 < abs(e) < 3e-3  # 18 um in the run noted in the handover (seed 1)
    assert res.verdict[j] == "fail"
    et = A.measured_lengths(lay, lay.centres(tt), directions=dt[lay.ends])[j] - lay.length[j]
    assert abs(et) < 2e-6  # the poles were touched: the gauge itself is not what errs
    assert (tmp_path / "run" / "points.csv").read_text().count("\n") == 1 + 12


# ----------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("args, message", [
    (["--mpe", "2"], "--mpe '2': give A,K"),
    (["--mpe", "a,b"], "--mpe 'a,b': A and K must be numbers"),
    (["--mpe", "5,-100"], "K = -100 must be a finite number > 0"),
    (["--preset", "no_such_preset"], "--preset 'no_such_preset': unknown machine preset"),
    (["--lengths", "20,40,60,80,300"], "--lengths: length 300 mm does not fit the work envelope"),
    (["--lengths", "20,40,60,x,90"], "--lengths '20,40,60,x,90': give 5 lengths in mm"),
    (["--lengths=-5,40,60,80,90"], "--lengths: length '-5' mm must be a finite number > 0"),
    (["--positions", "axis_z"], "--positions: unknown position 'axis_z'"),
    (["--repetitions", "0"], "--repetitions '0': must be an integer >= 1"),
])
def test_cli_bad_input_one_line_before_motion(args, message, capsys, tmp_path):
    from diagrams.cli import main

    out = tmp_path / "never"
    rc = main(["acceptance", "--out", str(out), *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and message in err, err
    assert not out.exists()  # nothing was written, nothing moved


def test_fast_path_acceptance_agrees_with_the_closed_forms_and_fails_an_as_built_twin(tmp_path, capsys):
    """The virtual CMM runs the same layout: exact with ideal devices, hundreds of um off on a Table-6 twin."""
    from diagrams.cli import main

    assert main(["acceptance", "--fast", "--ideal", "--out", str(tmp_path / "ideal")]) == 0
    rep = json.loads((tmp_path / "ideal" / "report_fast.json").read_text())
    assert rep["e0"]["measured"] == 105 and rep["e0"]["max_abs_error_um"] < 1e-3
    assert abs(rep["probing"]["P_SIZE_Sph_1x25_um"]) < 1e-3
    assert main(["acceptance", "--fast", "--set", "as_built.budget=table6", "--out", str(tmp_path / "twin")]) == 1
    rep = json.loads((tmp_path / "twin" / "report_fast.json").read_text())
    assert rep["e0"]["max_abs_error_um"] > 50 and rep["e0"]["verdict"] == "fail"
