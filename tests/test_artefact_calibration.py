"""Artefact calibration: recovers an as-built machine without a master CMM, names what it cannot see."""
import numpy as np
import pytest

from analysis import artefact_calibration as A
from analysis import as_built
from analysis import identification as I
from analysis import kinematics as K
from analysis.budgets import load_budget
from analysis.machine import dump_machine, load_machine

NOM = load_machine("thesis_prototype")
PLATE = A.ball_plate(2, 2, 0.06)


@pytest.fixture(scope="module")
def design():
    """A D-optimal 6-placement design from a small candidate set (fast), and its information."""
    cand = A.candidate_placements(NOM, PLATE, n_grid=2, tilts_deg=(0.0, 45.0), spins_deg=(0.0,))
    info, basis = A.placement_information(NOM, PLATE, cand)
    idx, logdet = A.d_optimal_design(info, 6)
    return cand, info, basis, idx, logdet


def _rms(e):
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def _noise_free(machine, artefact, placements):
    tips, pl, ball, _ = A.nominal_points(machine, artefact, placements)
    pose = K.inverse(machine, tips)
    return A.ArtefactData(artefact, pose.z, pose.laser, pl, ball, placements_guess=np.atleast_2d(placements))


def test_recovers_a_table6_machine_down_to_the_random_floor(design, tmp_path):
    cand, _, _, idx, _ = design
    true = as_built.apply(NOM, as_built.draw_deviations("table6", 7))
    truth, _ = A.to_gauge(NOM, true)  # the truth in the nominal frame datum (what an artefact can see)
    noisy = A.synthesize(true, PLATE, cand[idx], seed=1)
    noisy.placements_guess = None  # poses from the nominal model's sphere fits
    res = A.calibrate_artefact(NOM, noisy)
    clean = A.synthesize(true, PLATE, cand[idx], seed=1, sigma_stage=0, sigma_laser=0, sigma_probe=0)
    res0 = A.calibrate_artefact(NOM, clean)
    before = _rms(A.heldout_errors(NOM, truth))
    after = _rms(A.heldout_errors(res.machine, truth))
    floor_model = _rms(A.heldout_errors(res0.machine, truth))  # noise-free data: what the model leaves
    G = A.tip_parameter_jacobian(NOM, A.envelope_points(NOM, 500, 12))
    predicted = float(np.sqrt(np.mean(np.einsum("nip,pq,niq->n", G, res.covariance, G))))  # the random floor
    assert before > 100e-6  # Table 6: hundreds of um
    assert floor_model < 1e-6
    assert after < 3 * predicted and after < before / 10
    assert res.chi2_test.fits
    assert res.placements.shape == (6, 6)
    # A complete machine: it writes and loads as a preset and reads like the identified one.
    (tmp_path / "m.yaml").write_text(dump_machine(res.machine))
    back = load_machine(tmp_path / "m.yaml")
    assert np.abs(I.pack(back) - res.params).max() < 1e-12


def test_normalised_parameter_errors_are_standard_normal_over_repeated_noise(design):
    """Over repeated noise the errors match the stated covariance: per parameter ~N(0, 1), and the
    Mahalanobis distance on the identifiable subspace ~chi2 with n_identifiable dof."""
    cand, _, _, idx, _ = design
    true = as_built.apply(NOM, as_built.draw_deviations("table6", 3))
    p_true = I.pack(A.to_gauge(NOM, true)[0])
    D = A.param_scale()
    z, maha = [], []
    for seed in range(12):
        res = A.calibrate_artefact(NOM, A.synthesize(true, PLATE, cand[idx], seed=1000 + seed))
        free = res.sigma > 0
        z.append((res.params - p_true)[free] / res.sigma[free])
        x = (res.params - p_true) / D
        maha.append(x @ np.linalg.pinv(res.covariance / np.outer(D, D), rcond=1e-10, hermitian=True) @ x
                    / res.n_identifiable)
    z = np.array(z)
    assert 0.75 < z.std() < 1.3
    assert abs(z.mean()) < 0.3
    assert 0.6 < np.mean(maha) < 1.5  # chi2_11 / 11 averaged over 12: sd 0.12


def test_null_space_is_the_frames_rigid_motion(design):
    cand, _, _, idx, _ = design
    data = _noise_free(NOM, PLATE, cand[idx])
    # Slopes fixed (default): x, y, z translations exactly null; rotation about z only nearly
    # (it would need the slopes to turn by w*n_i, w*h_i); tilts identifiable.
    idt = A.calibrate_artefact(NOM, data).identifiability
    assert idt.n_null == 3
    for k in ("tx", "ty", "tz"):
        assert idt.motion_residual[k] < 1e-7
    assert 1e-6 < idt.motion_residual["rz"] < 1e-2
    assert idt.motion_residual["rx"] > 1e-2 and idt.motion_residual["ry"] > 1e-2
    # The three null singular vectors lie in the span of the translations.
    T = np.column_stack([A.frame_motions(NOM)[k][[n not in A.SLOPES for n in I.PARAM_NAMES]]
                         / A.param_scale()[[n not in A.SLOPES for n in I.PARAM_NAMES]] for k in ("tx", "ty", "tz")])
    Q, _ = np.linalg.qr(T)
    V = idt.vectors[:, -3:]
    assert np.linalg.norm(V - Q @ (Q.T @ V)) < 1e-5
    # Slopes free: the rotation about z joins them exactly, and the frame's tilts about x and y are
    # the next two, nearly null, directions (only the stages' scale, w * slope, sees them).
    idt_free = A.calibrate_artefact(NOM, data, fix=()).identifiability
    assert idt_free.n_null == 4 and idt_free.motion_residual["rz"] < 1e-7
    s = idt_free.singular_values / idt_free.singular_values[0]
    assert s[-6] < 1e-3 < s[-7]  # two nearly null directions above the four null ones
    Tt = np.column_stack([A.frame_motions(NOM)[k] / A.param_scale() for k in ("rx", "ry")])
    Qt, _ = np.linalg.qr(Tt)
    Vt = idt_free.vectors[:, -6:-4]
    assert np.linalg.norm(Qt.T @ Vt, axis=0).min() > 0.9
    # Vertical stage lines (recommended preset): the rotation about z is null with the slopes fixed too.
    rec = load_machine("recommended")
    idt_rec = A.calibrate_artefact(rec, _noise_free(rec, PLATE, A.naive_design(rec, 6))).identifiability
    assert idt_rec.n_null == 4 and idt_rec.motion_residual["rz"] < 1e-7


def test_frame_motion_is_invisible_exactly():
    """Independent of the Jacobian: a machine moved rigidly reads the same and its tips move rigidly."""
    true = as_built.apply(NOM, as_built.draw_deviations("table6", 11))
    moved, (w, tx, ty, tz) = A.to_gauge(NOM, true)
    assert abs(w) > 1e-6 and max(abs(tx), abs(ty), abs(tz)) > 1e-6  # a real motion
    tips = A.envelope_points(true, 50, 0)
    pose = K.inverse(true, tips)
    P = K.pivot_points(moved, pose.z)
    got, _ = K.trilaterate(P, pose.laser + moved.d[None])
    Rz = np.array([[np.cos(w), -np.sin(w), 0], [np.sin(w), np.cos(w), 0], [0, 0, 1]])
    assert np.abs(got - (tips @ Rz.T + [tx, ty, tz])).max() < 1e-12
    C, names = A.gauge_rows(NOM, np.ones(len(I.PARAM_NAMES), bool))
    assert np.abs(C[:4] @ (I.pack(moved) - I.pack(NOM))).max() < 1e-12  # the datum holds


def test_a_design_without_a_calibrated_length_leaves_the_machine_scale_nearly_unidentified():
    """One sphere at one spot has no length: the common dead distance (the legs' common length,
    the machine's scale) rests on the ball radius alone; a ball plate fixes it ~100x better."""
    c = np.asarray(NOM.envelope_centre)
    one = A.Artefact("one sphere", [[0, 0, 0]], 0.005)
    weak = A.calibrate_artefact(NOM, _noise_free(NOM, one, np.r_[0, 0, 0, c])).identifiability
    good = A.calibrate_artefact(NOM, _noise_free(NOM, PLATE, np.r_[0, 0, 0, c])).identifiability
    d = A.named_directions(NOM)["d_common"][[n not in A.SLOPES for n in I.PARAM_NAMES]]
    d = d / np.linalg.norm(d)

    def scale_sv(idt):  # the singular value of the direction closest to d_common (gauge excluded)
        k = int(np.argmax(np.abs(idt.vectors[:, :-idt.n_null].T @ d)))
        return idt.singular_values[k] / idt.singular_values[0], abs(idt.vectors[:, k] @ d)

    s_weak, overlap = scale_sv(weak)
    s_good, _ = scale_sv(good)
    assert overlap > 0.8
    assert s_weak < 1e-4 and s_good > 30 * s_weak


def test_d_optimal_design_beats_a_naive_one(design):
    _, info, basis, idx, logdet = design
    naive, _ = A.placement_information(NOM, PLATE, A.naive_design(NOM, 6))
    opt = A.design_summary(NOM, info[idx], basis)
    flat = A.design_summary(NOM, naive, basis)
    assert opt.log_det == pytest.approx(logdet)
    assert opt.log_det > flat.log_det + 1.0
    assert opt.condition_number < flat.condition_number
    assert opt.rms_tip_sigma < 0.9 * flat.rms_tip_sigma
    # The greedy + exchange result is at least as good as any random choice of 6.
    rng = np.random.default_rng(0)
    for _ in range(20):
        pick = rng.choice(len(info), 6, replace=False)
        assert np.linalg.slogdet(info[pick].sum(axis=0))[1] <= logdet + 1e-9


def test_chi2_test_verdicts_and_bad_values():
    rng = np.random.default_rng(0)
    r = rng.standard_normal(400)
    assert A.chi2_test(r, 390).verdict == "fits"
    bad = A.chi2_test(3 * r, 390)
    assert bad.verdict == "does not fit" and bad.p_value < 1e-6
    with pytest.raises(ValueError, match="chi2 = .* does not fit"):
        bad.require()
    assert A.chi2_test(0.3 * r, 390).verdict == "does not fit"  # sigmas too pessimistic
    with pytest.raises(ValueError, match="dof = 0"):
        A.chi2_test(r, 0)
    with pytest.raises(ValueError, match="residual 5 is not finite"):
        A.chi2_test(np.r_[r[:5], np.nan], 3)


def test_wrong_units_are_named():
    with pytest.raises(ValueError, match=r"stage reading\[2, 1\] = 100.0 m .*millimetres given"):
        A.check_reading_units(np.r_[np.zeros((2, 3)), [[0.0, 100.0, 0.0]]], np.full((3, 3), 0.1), NOM)
    with pytest.raises(ValueError, match=r"laser reading\[0, 0\] = 120.0 m"):
        A.check_reading_units(np.zeros((1, 3)), [[120.0, 0.1, 0.1]], NOM)
    with pytest.raises(ValueError, match="master tip"):
        A.check_reading_units(np.zeros((1, 3)), np.full((1, 3), 0.1), NOM, tip=[[0.0, 0.0, -309.0]])
    data = A.synthesize(NOM, PLATE, A.naive_design(NOM, 2), seed=0)
    data.stage = data.stage * 1e3  # the whole file in mm
    with pytest.raises(ValueError, match="stage reading.*millimetres given"):
        A.calibrate_artefact(NOM, data)


def test_budget_check_names_the_parameter_that_moved_too_far():
    scale, normal = as_built.budget_halfwidths(load_budget("table6"))
    moves = np.zeros(len(I.PARAM_NAMES))
    moves[I.PARAM_NAMES.index("g_b")] = 40e-6  # within +-50 um
    assert A.budget_check(moves, scale, normal).ok
    moves[I.PARAM_NAMES.index("o_c")] = 900e-6  # Table 6 z_i: +-250 um
    chk = A.budget_check(moves, scale, normal)
    assert [n for n, _, _ in chk.offenders] == ["o_c"]
    with pytest.raises(ValueError, match="parameter o_c moved by 900.0 um, more than its budget 250.0 um"):
        chk.require()
    sig = np.full(len(moves), 250e-6)  # a move within k sigma of the bound is not flagged
    assert A.budget_check(moves, scale, normal, sigma=sig).ok


def test_too_few_observations_are_refused():
    with pytest.raises(ValueError, match="10 residuals for 11 identifiable unknowns"):
        A.check_enough_observations(10, 11)
    one = A.Artefact("one sphere", [[0, 0, 0]], 0.005)
    data = _noise_free(NOM, one, np.r_[0, 0, 0, NOM.envelope_centre])
    fix = A.SLOPES + ("beta_ab", "beta_bc", "beta_ca")  # 8 machine parameters after the gauge + 3 position
    with pytest.raises(ValueError, match=r"9 residuals \(1 per point\) for 11 identifiable unknowns"):
        A.calibrate_artefact(NOM, data, fix=fix, rigidity=False)
    with pytest.raises(ValueError, match="ball 0 has 3 points"):
        A.ArtefactData(one, data.stage[:3], data.laser[:3], [0, 0, 0], [0, 0, 0])


def test_master_cmm_calibration_reports_its_chi_square():
    p = I.pack(NOM)
    p[[0, 2, 18]] += [3e-5, -2e-5, 1e-4]
    res = I.calibrate(NOM, I.synthesize(I.unpack(NOM, p), 30, seed=4))
    assert res.dof == 30 * 6 - 15
    assert A.chi2_test_value(res.chi2, res.dof).fits


def test_rigid_residual_removes_exactly_a_rigid_motion_and_keeps_a_scale():
    """The held-out figure 'after the best rigid motion' (Kabsch): a rotation plus a translation of the
    tips leaves nothing; a scale error s leaves s times the spread about the centroid."""
    from analysis.artefact_calibration import envelope_points, rigid_residual
    from analysis.machine import load_machine

    tips = envelope_points(load_machine("thesis_prototype"), 400, 3)
    th = 2e-3
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    assert np.abs(rigid_residual(tips @ R.T + [3e-4, -1e-4, 2e-4], tips)).max() < 1e-15
    c = tips.mean(axis=0)
    s = 1e-4
    e = rigid_residual(c + (tips - c) * (1 + s), tips)
    expected = s * np.sqrt(np.mean(np.sum((tips - c) ** 2, axis=1)))
    assert np.sqrt(np.mean(np.sum(e ** 2, axis=1))) == pytest.approx(expected, rel=1e-3)
