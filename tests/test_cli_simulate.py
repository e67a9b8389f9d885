"""``microcmm simulate --seeds``: the pooled check of the error model over repeated runs."""
import json

import pytest

from diagrams.cli import main
from analysis.statistics import wilson_interval


def test_wilson_interval_closed_form():
    # 95 of 100: centre (p + z^2/2n) / (1 + z^2/n), half width z sqrt(p q / n + z^2 / 4n^2) / (1 + z^2/n)
    lo, hi = wilson_interval(95, 100)
    assert lo == pytest.approx(0.8882, abs=2e-4) and hi == pytest.approx(0.9785, abs=2e-4)
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=2e-4)


def test_seeds_pool_the_coverage_of_repeated_runs(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["simulate", "--seeds", "2", "--plant", "kinematic", "--set", "job.n_points=3",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "seeds.json").read_text())
    seeds = summary["seeds"]
    assert [r["seed"] for r in seeds] == [1, 2] and all(r["ok"] and r["points"] == 3 for r in seeds)
    assert (out / "seed_1" / "points.csv").exists() and (out / "seed_2" / "report.json").exists()
    # each seed is its own run of the job: the same as simulating that seed alone
    one = json.loads((out / "seed_2" / "report.json").read_text())
    assert one["random_seed"] == 2
    pooled = summary["pooled"]
    assert pooled["points"] == 6
    inside = sum(round(r["inside_95"] * r["points"]) for r in seeds)
    assert pooled["inside_95"] == pytest.approx(inside / 6)
    assert pooled["mean_d2"] == pytest.approx(sum(r["mean_d2"] * r["points"] for r in seeds) / 6)
    assert "pooled:" in capsys.readouterr().out


def test_probe_qualification_removes_the_pretravel_bias(tmp_path):
    """--qualify on the reference sphere: the effective ball radius is the nominal less the mean
    pre-travel (between p_z and p_xy + variation of the TP8 model along the touched normals); a
    job with another seed measured with it has its radius bias removed."""
    from analysis.machine import load_machine
    from diagrams.scenario import ProbeModel

    from probing import FAST_PROBING as fast  # the same slow second touch, where the pre-travel is

    base = ["--plant", "kinematic", "--set", "job.n_points=13", "--set", "components.stage_positioning_error=false",
            *(a for k in fast for a in ("--set", k)), "--quiet"]
    assert main(["simulate", "--qualify", "--out", str(tmp_path / "q"), *base]) == 0
    q = json.loads((tmp_path / "q" / "qualification.json").read_text())
    pr, model = load_machine("thesis_prototype").probe, ProbeModel()
    lo = -(model.pretravel_xy + pr.pretravel_variation + pr.repeatability_2sigma)
    hi = -(model.pretravel_z - pr.repeatability_2sigma)
    assert lo * 1e6 <= q["shift_um"] <= hi * 1e6, q
    errs = []
    for extra in ([], ["--set", f"job.effective_ball_radius={q['effective_ball_radius_m']!r}"]):
        out = tmp_path / f"m{len(extra)}"
        assert main(["simulate", "--set", "random_seed=2", "--out", str(out), *base, *extra]) == 0
        errs.append(json.loads((out / "report.json").read_text())["fit"]["radius_error_um"])
    print(f"\nqualification {q['shift_um']:+.3f} um; radius errors {errs} um")
    assert abs(errs[0]) > 1.0 and abs(errs[1]) < 0.25 * abs(errs[0]), errs
