"""Studies that repeat the measurement job (the command line only prints them).

``seed_coverage(path, overrides, seeds, out)`` runs the job once per random seed
(every device's error draws change) into ``out/seed_<k>/`` and pools the check of
the error model: the fraction of points whose error against the true tip lies in
the predicted 95 % ellipsoid (with its 95 % Wilson interval over the pooled
points) and the mean squared Mahalanobis distance (3 if the predicted covariance
is right), per seed and pooled; the summary is also written to ``out/seeds.json``.
Points of one run share the seed's fixed errors (scale error, linearity curve), so
they are not independent: the interval is optimistic, the per-seed spread shows it.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from analysis.statistics import CHI2_3_95, wilson_interval


def seed_coverage(scenario_path, overrides, seeds, out, on_seed=None) -> dict:
    """Run the job for each seed in ``seeds``; ``on_seed(row, result)`` after each. Returns the summary."""
    from diagrams.job import run_job
    from diagrams.scenario import load_scenario

    out = Path(out)
    rows, m2_all = [], []
    for seed in seeds:
        sc = load_scenario(scenario_path, overrides=list(overrides) + [f"random_seed={seed}"])
        res = run_job(sc, out_dir=out / f"seed_{seed}")
        m2 = np.asarray(res.mahalanobis2, float)
        row = dict(seed=seed, points=int(len(m2)), ok=bool(res.ok), fault=res.fault,
                   radius_error_um=(res.fit.radius - res.true_radius) * 1e6 if res.fit else None,
                   form_um=res.fit.form_error * 1e6 if res.fit else None,
                   inside_95=float(np.mean(m2 <= CHI2_3_95)) if len(m2) else None,
                   mean_d2=float(np.mean(m2)) if len(m2) else None)
        rows.append(row)
        m2_all.extend(m2.tolist())
        if on_seed is not None:
            on_seed(row, res)
    m2 = np.asarray(m2_all)
    n, inside = int(len(m2)), int(np.sum(m2 <= CHI2_3_95))
    lo, hi = wilson_interval(inside, n)
    summary = dict(seeds=rows, pooled=dict(points=n, inside_95=inside / n if n else None, wilson_95=[lo, hi],
                                           mean_d2=float(np.mean(m2)) if n else None, expected_mean_d2=3.0))
    (out / "seeds.json").write_text(json.dumps(summary, indent=2))
    return summary


def program_coverage(program_path, scenario_path, overrides, seeds, out, on_seed=None) -> dict:
    """Run a measurement program once per seed; how often each result lies within its stated U = 2u.

    The simulated part is its nominal geometry exactly, so every evaluation's true
    value is its nominal (0 for form, orientation and true position). Per seed and
    evaluation: the measured value, u, the error against the truth and whether
    |error| <= 2u; pooled: the fraction inside with its 95 % Wilson interval. The
    summary is also written to ``out/coverage.json``.
    """
    from diagrams.program import load_program
    from diagrams.program_run import run_program
    from diagrams.scenario import load_scenario

    out = Path(out)
    rows = []
    for seed in seeds:
        program = load_program(program_path)
        sc = load_scenario(scenario_path, overrides=list(overrides) + [f"random_seed={seed}"])
        res = run_program(program, sc, out / f"seed_{seed}")
        for e in res.evaluations:
            err = e.value - e.nominal
            rows.append(dict(seed=seed, evaluation=e.name, kind=e.kind, value=e.value, u=e.u, error=err,
                             inside=bool(np.isfinite(err) and abs(err) <= 2 * e.u), verdict=e.verdict,
                             ok=bool(res.ok)))
        if on_seed is not None:
            on_seed(seed, res, rows[-len(res.evaluations):] if res.evaluations else [])
    n, k = len(rows), sum(r["inside"] for r in rows)
    lo, hi = wilson_interval(k, n)
    # form and orientation: the true value 0 is a bound of the result (a measured form is >= 0 and
    # carries the noise's own form), so they are counted apart from sizes, distances and positions
    bound = ("flatness", "straightness", "roundness", "cylindricity", "sphericity", "parallelism",
             "perpendicularity", "position")
    sized = [r for r in rows if r["kind"] not in bound]
    ks = sum(r["inside"] for r in sized)
    lo_s, hi_s = wilson_interval(ks, len(sized))
    per = {}
    for r in rows:
        p = per.setdefault(r["evaluation"], [0, 0])
        p[0] += r["inside"]
        p[1] += 1
    summary = dict(results=rows, pooled=dict(results=n, inside_2u=k / n if n else None, wilson_95=[lo, hi]),
                   sizes_and_distances=dict(results=len(sized), inside_2u=ks / len(sized) if sized else None,
                                            wilson_95=[lo_s, hi_s]),
                   per_evaluation={name: dict(inside=a, results=b) for name, (a, b) in per.items()})
    out.mkdir(parents=True, exist_ok=True)
    (out / "coverage.json").write_text(json.dumps(summary, indent=2, default=float))
    return summary


def as_built_errors(scenario_path, overrides, seeds, out, budget: str = "table6", on_seed=None) -> dict:
    """The twin as built, per seed: its point errors against the error model's prediction for ``budget``.

    Each seed draws a new as-built machine from ``budget`` (``as_built.budget``) and new
    device errors; the controller keeps the preset. Per seed: the RMS point error per
    axis (measured ball centre minus the true one) and the fitted sphere's centre and
    radius errors. The prediction is the analytical model of ``analysis/uncertainty.py``
    for the same budget and the job's estimator at the true points (the ``microcmm
    uncertainty`` figures). Pooled over the seeds: the RMS error per axis against the
    predicted sigma (a ratio near 1 if the model is right) and the mean squared
    Mahalanobis distance of the errors (3 if right). The points of one seed share its
    machine, so they are strongly correlated: the seeds, not the points, are the samples.
    Table 6 gives the laser reading +-50 um; the twin's lasers err by their datasheet
    linearity (+-0.2 % FSO, 400 um worst case): the summary also gives the prediction
    with the budget's ``r_i`` term at that bound.
    """
    import copy

    from analysis import uncertainty as U
    from analysis.budgets import load_budget
    from diagrams.job import run_job
    from diagrams.scenario import load_scenario

    out = Path(out)
    rows, errs, sig, sig_dev, d2 = [], [], [], [], []
    for seed in seeds:
        sc = load_scenario(scenario_path, overrides=list(overrides) + [f"as_built.budget={budget}",
                                                                       f"random_seed={seed}"])
        res = run_job(sc, out_dir=out / f"seed_{seed}")
        from analysis.machine import load_machine

        nominal = load_machine(sc.machine)
        est = res.estimator if res.estimator in ("fused", "trilateration", "sequential") else "fused"
        pred = U.analytical(nominal, budget, res.true, estimator=est)
        # the same budget with its laser-reading term at the twin's laser linearity bound
        b_dev = copy.deepcopy(load_budget(budget))
        if sc.components.on("laser_linearity"):
            for t in b_dev.terms:
                if t.source == "r_i":
                    t.value, t.values = max(float(t.value), float(nominal.laser.linearity)), []
        pred_dev = U.analytical(nominal, b_dev, res.true, estimator=est)
        e = np.asarray(res.errors, float)
        errs.append(e)
        sig.append(pred.sigma)
        sig_dev.append(pred_dev.sigma)
        d2.append(np.einsum("ni,nij,nj->n", e, np.linalg.inv(pred.cov), e))
        row = dict(seed=seed, ok=bool(res.ok), points=int(len(e)),
                   rms_error_um=(np.sqrt(np.mean(e**2, axis=0)) * 1e6).tolist(),
                   predicted_sigma_um=(np.sqrt(np.mean(pred.sigma**2, axis=0)) * 1e6).tolist(),
                   centre_error_um=((res.fit.centre - res.true_centre) * 1e6).tolist() if res.fit else None,
                   radius_error_um=res.radius_error * 1e6 if res.fit else None)
        rows.append(row)
        if on_seed is not None:
            on_seed(row, res)
    e, s, sd, d2 = np.concatenate(errs), np.concatenate(sig), np.concatenate(sig_dev), np.concatenate(d2)
    rms_e = np.sqrt(np.mean(e**2, axis=0))
    summary = dict(budget=budget, seeds=rows, pooled=dict(
        points=int(len(e)), rms_error_um=(rms_e * 1e6).tolist(),
        predicted_sigma_um=(np.sqrt(np.mean(s**2, axis=0)) * 1e6).tolist(),
        ratio=(rms_e / np.sqrt(np.mean(s**2, axis=0))).tolist(),
        predicted_sigma_with_device_lasers_um=(np.sqrt(np.mean(sd**2, axis=0)) * 1e6).tolist(),
        ratio_with_device_lasers=(rms_e / np.sqrt(np.mean(sd**2, axis=0))).tolist(),
        mean_d2=float(np.mean(d2)), expected_mean_d2=3.0, inside_95=float(np.mean(d2 <= CHI2_3_95))))
    out.mkdir(parents=True, exist_ok=True)
    (out / "as_built.json").write_text(json.dumps(summary, indent=2))
    return summary
