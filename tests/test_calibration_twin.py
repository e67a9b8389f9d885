"""Master-CMM calibration on the twin: measured through the executor, identified, checked, written as a preset."""
import json

import numpy as np
import pytest

from analysis import identification as I
from analysis.machine import dump_machine, load_machine
from diagrams import calibration_run as CR
from diagrams.cli import main

NOM = load_machine("thesis_prototype")
COLS = ",".join(CR.COLS)


def _write_csv(path, data, scale=1e3):
    rows = np.column_stack([data.stage, data.laser, data.tip]) * scale
    path.write_text(COLS + "\n" + "\n".join(",".join(f"{v:.9f}" for v in r) for r in rows) + "\n")


def test_poses_fill_the_envelope_reachably():
    tips = CR.calibration_poses(NOM, 27, seed=2)
    c, half = np.asarray(NOM.envelope_centre), NOM.envelope_size / 2
    assert np.all(np.abs(tips - c) <= half)
    # stratified: one pose per cell of the 3 x 3 x 3 grid
    cells = np.floor((tips - (c - 0.9 * half)) / (1.8 * half / 3)).astype(int)
    assert len({tuple(x) for x in np.clip(cells, 0, 2)}) == 27


def test_synthetic_calibration_reaches_the_floor_on_held_out_poses(tmp_path):
    assert main(["calibrate", "--simulate", "40", "--seed", "3", "--out", str(tmp_path)]) == 0
    rep = json.loads((tmp_path / "report.json").read_text())
    r = rep["check"]["residual_rms_um"]
    assert rep["check"]["poses_held_out"] == 8
    assert r["nominal_model"] > 5 * r["calibrated_model"]  # Table 6 deviations: ~100 um before
    assert r["calibrated_model"] < 1.5 * r["random_floor"]  # after: the noise, within a factor
    assert rep["check"]["chi2"]["verdict"] == "fits"  # the synthetic noise is what the sigmas say
    machine = load_machine(tmp_path / "calibrated_machine.yaml")  # a complete preset, offsets included
    assert [line.o for line in machine.pivot_lines] == pytest.approx(rep["stage_offsets_mm"], abs=1e-12, rel=0) or \
        np.allclose([line.o * 1e3 for line in machine.pivot_lines], rep["stage_offsets_mm"], atol=1e-9)
    # ... and its identification's covariance: the reported standard uncertainties, widened by chi2/dof if > 1
    sig = np.array([rep["parameters"][n]["std_uncertainty"] for n in I.PARAM_NAMES])
    birge = max(1.0, rep["check"]["chi2"]["value"] / rep["check"]["chi2"]["dof"])
    assert np.allclose(np.sqrt(np.diag(machine.geometry_covariance)), sig * np.sqrt(birge), rtol=1e-9, atol=1e-15)


def test_bad_pose_files_are_refused_with_the_row_and_value(tmp_path, capsys):
    data = I.synthesize(NOM, 12, seed=1)
    metres = tmp_path / "metres.csv"
    _write_csv(metres, data, scale=1.0)  # metres in the millimetre columns
    assert main(["calibrate", "--data", str(metres), "--out", str(tmp_path / "o1")]) == 2
    err = capsys.readouterr().err
    assert "row 2" in err and "metres given for millimetres" in err
    few = tmp_path / "few.csv"
    _write_csv(few, I.CalibrationData(stage=data.stage[:5], laser=data.laser[:5], tip=data.tip[:5]))
    assert main(["calibrate", "--data", str(few), "--holdout", "0", "--out", str(tmp_path / "o2")]) == 2
    assert "identifiable unknowns" in capsys.readouterr().err
    swapped = tmp_path / "swapped.csv"
    d2 = I.CalibrationData(stage=data.stage, laser=data.laser[:, [1, 0, 2]], tip=data.tip)
    _write_csv(swapped, d2)
    assert main(["calibrate", "--data", str(swapped), "--out", str(tmp_path / "o3")]) == 2
    assert "swapped columns" in capsys.readouterr().err


def test_optimistic_sigmas_and_moves_beyond_the_budget_are_warned(tmp_path, capsys):
    from analysis.as_built import apply, draw_deviations

    true = apply(NOM, draw_deviations("table6", seed=5))  # a prototype off by Table 6
    f = tmp_path / "poses.csv"
    _write_csv(f, I.synthesize(true, 30, seed=2, sigma_tip=2e-6, sigma_laser=20e-6))
    # stated sigmas 40x too small, and a budget (the recommended design's) the prototype does not meet
    assert main(["calibrate", "--data", str(f), "--sigma-tip-um", "0.05", "--sigma-laser-um", "0.5",
                 "--budget", "table7_design", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    rep = json.loads((tmp_path / "o" / "report.json").read_text())
    assert rep["check"]["chi2"]["verdict"] == "does not fit" and "warning: chi2" in out
    assert not rep["check"]["budget"]["ok"] and "more than its budget" in out


def test_master_cmm_on_the_twin_recovers_the_as_built_machine(tmp_path):
    """Ideal devices, a twin off by given deviations: measured through the executor, calibrated to the noise."""
    from diagrams.scenario import load_scenario, twin_machine

    dev = "{g_a: 8.0e-5, m_b: -6.0e-5, o_a: 2.0e-4, o_c: -1.5e-4, d_b: 1.0e-4, beta_bc: 5.0e-4}"
    sc = load_scenario(None, overrides=["components.ideal=true", "plant=kinematic", f"as_built.deviations={dev}"])
    true = twin_machine(sc)
    tips = CR.calibration_poses(NOM, 12, seed=4)
    data = CR.measure_master_cmm(sc, tips, tmp_path, sigma_master=1e-6, seed=1)
    on_disk = CR.load_poses(tmp_path / "poses.csv", NOM)  # every pose written as taken
    np.testing.assert_allclose(on_disk.tip, data.tip, atol=1e-11)
    # the rows are the twin's: the true geometry explains them to the master's noise
    assert CR.rms(CR.tip_residuals(true, data)) < 3e-6
    res, rep = CR.calibrate_and_check(NOM, data, sigma_tip=1e-6, sigma_laser=1e-6, holdout=0.2, true=true)
    r = rep["residual_rms_um"]
    assert r["nominal_model"] > 50  # the deviations: ~100 um at the tip
    assert r["calibrated_model"] < 5  # after: a few um (the master's 1 um noise, 10 fitted poses)
    free = res.sigma > 0
    z = (res.params - I.pack(true))[free] / res.sigma[free]
    assert np.abs(z).max() < 4.5
    # the loop closed: the acceptance test on the same twin, before and after (virtual CMM, ideal
    # devices): the geometry's length errors go, what is left is the identification's few um
    preset = tmp_path / "calibrated.yaml"
    preset.write_text(dump_machine(res.machine))
    acc = CR.reaccept(sc, preset)
    assert acc["nominal"]["e0_max_abs_um"] > 10 * acc["calibrated"]["e0_max_abs_um"], acc
    assert acc["calibrated"]["e0_max_abs_um"] < 5 and acc["calibrated"]["e0_verdict"] == "pass", acc
    exact = tmp_path / "true.yaml"  # the twin's own geometry as the preset: no length error at all
    exact.write_text(dump_machine(true))
    assert CR.reaccept(sc, exact)["calibrated"]["e0_max_abs_um"] < 1e-3


def test_artefact_calibration_command_recovers_the_machine_without_a_master(tmp_path, capsys):
    assert main(["calibrate", "--artefact", "ball_plate", "--simulate", "6", "--seed", "2",
                 "--out", str(tmp_path)]) == 0
    rep = json.loads((tmp_path / "report.json").read_text())
    r = rep["recovery"]
    assert r["rms_before"] > 50e-6 and r["rms_after"] < 2 * r["predicted_rms_after"]
    assert rep["identifiability"]["null_directions"] >= 3  # the frame's translation at least
    load_machine(tmp_path / "calibrated_machine.yaml")


def test_artefact_probed_on_the_twin_lies_on_the_true_balls(tmp_path):
    """The executor's points on an as-built twin: their raw readings put the tip on the true sphere."""
    from analysis import artefact_calibration as AC
    from analysis import kinematics as K
    from diagrams.scenario import load_scenario, twin_machine

    sc = load_scenario(None, overrides=["components.ideal=true", "plant=kinematic",
                                        "as_built.deviations={o_b: 2.0e-4, d_a: -1.0e-4}"])
    true = twin_machine(sc)
    art = AC.ball_bar(length=0.06)
    placement = np.array([[0.0, 0.0, 0.0, *NOM.envelope_centre]])
    data = CR.measure_artefact(sc, art, placement, tmp_path, directions=AC.probe_directions(rings=((90.0, 4),)))
    assert len(data.stage) == 2 * 5 and (tmp_path / "placement_1" / "points.csv").exists()
    tip = K.trilaterate(K.pivot_points(true, data.stage), data.laser + true.d[None])[0]
    centres = AC.ball_centres(art, placement)[0][data.ball]
    gap = np.linalg.norm(tip - centres, axis=1) - (art.radii[data.ball] + NOM.probe.stylus_ball_radius)
    assert np.abs(gap).max() < 1e-6  # on the true ball (ideal devices: no pre-travel, no noise)
    nominal_tip = K.trilaterate(K.pivot_points(NOM, data.stage), data.laser + NOM.d[None])[0]
    gap_nom = np.linalg.norm(nominal_tip - centres, axis=1) - (art.radii[data.ball] + NOM.probe.stylus_ball_radius)
    assert np.abs(gap_nom).max() > 20e-6  # the nominal model does not see it there: what calibration fixes
