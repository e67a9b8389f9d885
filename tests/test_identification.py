"""Identification: recovers a perturbed machine; its uncertainties are honest."""
import json

import numpy as np
import pytest

from analysis import identification as I
from analysis.machine import load_machine
from diagrams.cli import main

NOM = load_machine("thesis_prototype")


def _perturbed(seed):
    rng = np.random.default_rng(seed)
    p = I.pack(NOM)
    for k, n in enumerate(I.PARAM_NAMES):
        half = {"g": 50e-6, "m": 50e-6, "b": np.radians(0.05), "d": 110e-6, "o": 250e-6}.get(n[0], 0.0)
        p[k] += rng.uniform(-half, half)
    return p


def test_noise_free_data_recover_the_truth():
    p_true = _perturbed(1)
    data = I.synthesize(I.unpack(NOM, p_true), 25, seed=3, sigma_tip=1e-12, sigma_laser=1e-12)
    res = I.calibrate(NOM, data, sigma_tip=1e-9, sigma_laser=1e-9)
    free = res.sigma > 0
    assert np.abs(res.params - p_true)[free].max() < 1e-9
    assert res.residual_rms_tip < 1e-10


def test_normalised_errors_are_standard_normal_over_repeated_calibrations():
    """The stated standard uncertainties match the actual scatter (independent: repeated noise)."""
    p_true = _perturbed(2)
    true = I.unpack(NOM, p_true)
    z = []
    for seed in range(25):
        data = I.synthesize(true, 30, seed=100 + seed, sigma_tip=2e-6, sigma_laser=20e-6)
        res = I.calibrate(NOM, data, sigma_tip=2e-6, sigma_laser=20e-6)
        free = res.sigma > 0
        z.append((res.params - p_true)[free] / res.sigma[free])
    z = np.array(z)
    assert 0.6 < z.std() < 1.3
    assert abs(z.mean()) < 0.3


def test_bad_calibration_data_are_named():
    with pytest.raises(ValueError, match="at least 4 poses"):
        I.CalibrationData(stage=np.zeros((2, 3)), laser=np.zeros((2, 3)), tip=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="'laser' must have shape"):
        I.CalibrationData(stage=np.zeros((5, 3)), laser=np.zeros((5, 2)), tip=np.zeros((5, 3)))
    data = I.synthesize(NOM, 6, seed=0)
    with pytest.raises(ValueError, match="unknown parameter"):
        I.calibrate(NOM, data, fix=("beta_xy",))


def test_calibrate_command_writes_a_loadable_machine(tmp_path):
    assert main(["calibrate", "--simulate", "30", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["recovery"]["max_abs_normalised_error"] < 4.5
    m = load_machine(tmp_path / "calibrated_machine.yaml")
    assert m.name == "thesis_prototype_calibrated"
