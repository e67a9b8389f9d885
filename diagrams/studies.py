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

from analysis import virtual_cmm as V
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


def scenario_task(scenario) -> V.ScenarioTask:
    """The sphere job of ``scenario`` (``diagrams.scenario.Scenario``) as the fast path's inputs."""
    from analysis.machine import load_machine
    from diagrams.job import resolve_estimator, station_weights
    from diagrams.job_targets import effective_ball_radius, job_workpiece, sphere_targets

    m = load_machine(scenario.machine)
    job = scenario.job
    g = sphere_targets(scenario, m, job)
    model = V.device_model(scenario, m)
    z0 = np.asarray(scenario.initial_heights if scenario.initial_heights else m.reference_heights, float)
    return V.ScenarioTask(machine=m, contacts=g.contacts, directions=-g.normals, model=model,
                        weights=station_weights(scenario, m, job.n_average),
                        motion=V.program_motion(m, g.contacts, -g.normals, job, scenario.workpieces, z0,
                                              model.move_length),
                        workpiece=job_workpiece(scenario, job.workpiece), sphere_centre=g.true_centre,
                        sphere_radius=g.true_radius, ball_radius=effective_ball_radius(job, g),
                        estimator=resolve_estimator(job))


def as_built_errors(scenario_path, overrides, seeds, out, budget: str = "table6", n_virtual: int = 10000,
                    on_seed=None) -> dict:
    """The twin as built, per seed: its sphere job against the error model and the virtual CMM.

    Each seed draws a new as-built machine from ``budget`` (``as_built.budget``) and new
    device errors; the controller keeps the preset. Per seed: the RMS point error per
    axis (measured ball centre minus the true one), the fitted sphere's errors, and
      * the analytical model of ``analysis/uncertainty.py`` for the budget and the job's
        estimator at the true points (the ``microcmm uncertainty`` figures); Table 6 gives
        the laser reading +-50 um while the twin's lasers err by their datasheet linearity
        (+-0.2 % FSO, 400 um worst case), so the prediction with the budget's ``r_i`` term
        at that bound is given too;
      * the virtual CMM (``analysis/virtual_cmm.py``): (a) the same twin (its deviations
        and its devices' draws) point by point: chi2 per dof of the diagram's errors
        against the fast path's per-point spread; (b) a population of ``n_virtual``
        virtual machines drawn from the budget, independent of the twins: is each result
        inside the population's 95 % interval (JCGM 101), and the per-point error spread
        of the diagram against the population's.
    The points of one seed share its machine: the seeds, not the points, are the samples.
    """
    import copy

    from analysis import identification as I
    from analysis import uncertainty as U
    from analysis.as_built import draw_deviations
    from analysis.budgets import load_budget
    from analysis.machine import load_machine
    from diagrams.job import run_job
    from diagrams.scenario import load_scenario, twin_machine

    out = Path(out)
    seeds = list(seeds)
    base = list(overrides) + [f"as_built.budget={budget}"]
    st = scenario_task(load_scenario(scenario_path, overrides=base + [f"random_seed={seeds[0]}"]))
    pop = V.sphere_task(st.machine, draw_deviations(budget, 987654321, n_virtual), st.contacts, st.directions,
                        st.model, np.random.default_rng(123456789), sphere_centre=st.sphere_centre,
                        sphere_radius=st.sphere_radius, ball_radius=st.ball_radius, surface=st.workpiece,
                        motion=st.motion, estimator=st.estimator, weights=st.weights)
    e_pop = pop.measurement.errors[pop.measurement.ok]
    rows, errs, sig, sig_dev, d2, twin_err = [], [], [], [], [], []
    for seed in seeds:
        sc = load_scenario(scenario_path, overrides=base + [f"random_seed={seed}"])
        res = run_job(sc, out_dir=out / f"seed_{seed}")
        if not res.ok or not np.all(np.isfinite(res.true)):
            rows.append(dict(seed=seed, ok=False, fault=res.fault))
            if on_seed is not None:
                on_seed(rows[-1], res)
            continue
        nominal = load_machine(sc.machine)
        pred = U.analytical(nominal, budget, res.true, estimator=st.estimator)
        b_dev = copy.deepcopy(load_budget(budget))
        if sc.components.on("laser_linearity"):
            for t in b_dev.terms:
                if t.source == "r_i":
                    t.value, t.values = max(float(t.value), float(nominal.laser.linearity)), []
        pred_dev = U.analytical(nominal, b_dev, res.true, estimator=st.estimator)
        e = np.asarray(res.errors, float)
        errs.append(e)
        sig.append(pred.sigma)
        sig_dev.append(pred_dev.sigma)
        d2.append(np.einsum("ni,nij,nj->n", e, np.linalg.inv(pred.cov), e))
        dev = I.pack(twin_machine(sc)) - I.pack(nominal)
        cmp_ = V.compare_points(e, V.same_twin(st, dev, seed))
        twin_err.append(cmp_["mean_errors"])
        y = {"centre_x": res.fit.centre[0], "centre_y": res.fit.centre[1], "centre_z": res.fit.centre[2],
             "radius": res.fit.radius, "form": res.fit.form_error}
        inside = {}
        for name, dist in pop.distributions.items():
            lo, hi = dist.coverage_interval(y[name])
            inside[name] = bool(lo <= pop.truth[name] <= hi)
        row = dict(seed=seed, ok=True, points=int(len(e)),
                   rms_error_um=(np.sqrt(np.mean(e**2, axis=0)) * 1e6).tolist(),
                   predicted_sigma_um=(np.sqrt(np.mean(pred.sigma**2, axis=0)) * 1e6).tolist(),
                   centre_error_um=((res.fit.centre - res.true_centre) * 1e6).tolist(),
                   radius_error_um=res.radius_error * 1e6,
                   same_twin_chi2_per_dof=cmp_["chi2_per_dof"], same_twin_rms_difference_um=cmp_["rms_difference_um"],
                   same_twin_rms_noise_um=cmp_["rms_noise_um"], inside_virtual_cmm_95=inside)
        rows.append(row)
        if on_seed is not None:
            on_seed(row, res)
    good = [r for r in rows if r["ok"]]
    summary = dict(budget=budget, n_virtual=n_virtual, seeds=rows,
                   virtual_cmm={k: v.as_dict() for k, v in pop.distributions.items()})
    if good:
        e, s, sd, d2 = np.concatenate(errs), np.concatenate(sig), np.concatenate(sig_dev), np.concatenate(d2)
        rms_e = np.sqrt(np.mean(e**2, axis=0))
        E_d = np.array(errs)
        summary["pooled"] = dict(
            twins=len(good), points=int(len(e)), rms_error_um=(rms_e * 1e6).tolist(),
            predicted_sigma_um=(np.sqrt(np.mean(s**2, axis=0)) * 1e6).tolist(),
            ratio=(rms_e / np.sqrt(np.mean(s**2, axis=0))).tolist(),
            predicted_sigma_with_device_lasers_um=(np.sqrt(np.mean(sd**2, axis=0)) * 1e6).tolist(),
            ratio_with_device_lasers=(rms_e / np.sqrt(np.mean(sd**2, axis=0))).tolist(),
            mean_d2=float(np.mean(d2)), expected_mean_d2=3.0, inside_95=float(np.mean(d2 <= CHI2_3_95)),
            virtual_cmm_spread_ratio_xyz=(np.sqrt(np.mean(E_d**2, axis=(0, 1)))
                                          / np.sqrt(np.mean(e_pop**2, axis=(0, 1)))).tolist(),
            virtual_cmm_spread_ratio_paired=float(np.sqrt(np.mean(E_d**2)) / np.sqrt(np.mean(np.array(twin_err)**2))),
            virtual_cmm_inside_95={k: float(np.mean([r["inside_virtual_cmm_95"][k] for r in good]))
                                   for k in pop.distributions},
            same_twin_chi2_per_dof_mean=float(np.mean([r["same_twin_chi2_per_dof"] for r in good])))
    out.mkdir(parents=True, exist_ok=True)
    (out / "as_built.json").write_text(json.dumps(summary, indent=2, default=float))
    return summary
