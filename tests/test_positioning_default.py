"""The default positioning (``job.max_correction = 0``: trust the stage counts) positions the approach
start better than the thesis's laser correction with the prototype's lasers (BUILD.md, the executor)."""
import numpy as np

from diagrams.job import run_job
from diagrams.scenario import load_scenario
from systems.job_spec import JobSpec

BASE = ["plant=kinematic", "job.n_points=4", "random_seed=1"]  # deterministic: the seed fixes every device error


def _positioning(tmp_path, name, *extra):
    res = run_job(load_scenario(None, [*BASE, *extra]), out_dir=tmp_path / name)
    assert res.ok, res.fault
    pe = np.asarray(res.positioning_error, float)
    assert len(pe) >= 4 and np.all(np.isfinite(pe)), pe
    return pe


def test_the_default_positions_better_than_the_thesis_correction(tmp_path):
    assert JobSpec().max_correction == 0.0
    default = _positioning(tmp_path, "default")
    thesis = _positioning(tmp_path, "thesis", "job.max_correction=0.3e-3")
    print(f"\napproach start error, mean: default {default.mean() * 1e6:.1f} um, thesis correction "
          f"{thesis.mean() * 1e6:.1f} um")
    # The laser correction moves the start by the trilateration's error (tens to hundreds of um with
    # 14-bit lasers over 200 mm); the counts carry only the stages' scale and per-move errors.
    assert default.mean() < thesis.mean()
