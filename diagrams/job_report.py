"""The measurement job's outputs: report.json / report.txt, sphere.png, replay.html.

``make_report`` turns a finished job (``diagrams.job.JobResult``) into the report
dict; ``write_reports``, ``plot_job`` and ``write_replay`` write it.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from analysis import kinematics as K
from analysis.statistics import CHI2_3_95
from diagrams.job_targets import effective_ball_radius
from diagrams.scenario import as_built_report


def make_report(scenario: Scenario, res: JobResult, parts: JobParts, points) -> dict:
    job = scenario.job
    g = parts.geometry
    rep = {
        "machine": scenario.machine,
        "as_built": as_built_report(scenario),
        "ideal_components": bool(scenario.components.ideal),
        "plant": res.plant,
        "controller": res.controller,
        "estimator": res.estimator,
        "random_seed": scenario.random_seed,
        "result": "done" if res.ok else ("fault" if res.mode == "FAULT" else f"stopped in {res.mode}"),
        "fault": res.fault,
        "motors_stopped": res.motors_stopped,
        "points_measured": res.n_points,
        "single_touch_points": int(sum(1 for p in points if p.touches == 1)) if job.touch_speed > 0 else None,
        "points_planned": res.n_targets,
        "sphere_nominal": {"centre_mm": (g.centre * 1e3).tolist(), "radius_mm": g.radius * 1e3},
        "sphere_true": {"centre_mm": (g.true_centre * 1e3).tolist(), "radius_mm": g.true_radius * 1e3},
        "stylus_ball_radius_mm": effective_ball_radius(job, g) * 1e3,
        "nominal_ball_radius_mm": g.ball_radius * 1e3,
        "pattern": "ISO 10360-5 single-stylus form test: 1 pole + 4 @ 22.5 + 8 @ 45 + 4 @ 67.5 + 8 @ 90 deg "
                   "from the pole (first n_points)",
        "timing": {
            "sim_time_s": res.sim_time, "wall_time_s": res.wall_time, "real_time_factor": res.rtf,
            "time_per_point_s": float(np.mean(res.point_times)) if len(res.point_times) else None,
        },
    }
    if res.fit is not None:
        f = res.fit
        rep["fit"] = f.as_dict()
        rep["fit"]["method"] = ("geometric least squares (scipy least_squares, Levenberg-Marquardt) on the "
                                "ball centres; radius compensated by the stylus ball radius (outside touches)")
        rep["fit"]["radius_error_um"] = res.radius_error * 1e6
        rep["fit"]["centre_error_um"] = ((f.centre - g.true_centre) * 1e6).tolist()
        if res.fit_true is not None:
            rep["fit_of_true_centres"] = {"radius_error_um": (res.fit_true.radius - g.true_radius) * 1e6,
                                          "form_error_um": res.fit_true.form_error * 1e6}
    if res.n_points and np.all(np.isfinite(res.true)):
        e = res.errors
        en = np.linalg.norm(e, axis=1)
        rep["point_errors"] = {
            "mean_um": (e.mean(axis=0) * 1e6).tolist(), "rms_norm_um": float(np.sqrt(np.mean(en ** 2)) * 1e6),
            "max_norm_um": float(en.max() * 1e6),
        }
        if np.all(np.isfinite(res.cov)):
            sig = np.sqrt(np.einsum("nii->ni", res.cov))
            rep["point_errors"]["mean_sigma_um"] = (sig.mean(axis=0) * 1e6).tolist()
        if np.isfinite(res.coverage95):
            rep["point_errors"]["inside_predicted_95pct"] = res.coverage95
            rep["point_errors"]["chi2_3dof_95"] = CHI2_3_95
    if len(res.positioning_error):
        pe = res.positioning_error
        rep["positioning"] = {"mean_error_um": float(np.nanmean(pe) * 1e6), "max_error_um": float(np.nanmax(pe) * 1e6)}
    return rep


def write_reports(res: JobResult, out: Path, text_lines=(), json_default=float):
    """report.json (``json_default``: what JSON cannot serialise) and report.txt (plus ``text_lines``),
    each written to a temporary file, fsync'ed and renamed (a power cut leaves the old or the new one)."""
    from diagrams.run_folder import write_atomic

    write_atomic(out / "report.json", json.dumps(res.report, indent=2, default=json_default))
    r = res.report
    lines = [f"micro-CMM sphere job: {r['result'].upper()}",
             f"machine {r['machine']} ({'ideal components' if r['ideal_components'] else 'component errors on'}), "
             f"plant {r['plant']}, controller {r['controller']}, estimator {r['estimator']}",
             f"points measured {r['points_measured']} / {r['points_planned']}"]
    if r["fault"]:
        lines.append(f"FAULT: {r['fault']}")
        lines.append(f"motors stopped: {r['motors_stopped']}")
    if "fit" in r:
        f = r["fit"]
        lines += [f"sphere fit ({f['n_points']} points, geometric least squares, probe radius "
                  f"{r['stylus_ball_radius_mm']:.4f} mm compensated):",
                  f"  radius      {f['radius_mm']:.6f} mm  (true {r['sphere_true']['radius_mm']:.6f} mm, "
                  f"error {f['radius_error_um']:+.4f} um)",
                  f"              fit sigma {f['sigma_radius_mm'] * 1e3:.4f} um from the residuals only "
                  "(systematic errors such as the stages' scale error are not in it)",
                  f"  form error  {f['form_error_um']:.4f} um  (rms residual {f['rms_residual_um']:.4f} um)",
                  "  centre      (" + ", ".join(f"{v:.6f}" for v in f["centre_mm"]) + ") mm, error ("
                  + ", ".join(f"{v:+.3f}" for v in f["centre_error_um"]) + ") um"]
    if "point_errors" in r:
        pe = r["point_errors"]
        lines.append(f"point errors vs true tip: rms |e| {pe['rms_norm_um']:.3f} um, max {pe['max_norm_um']:.3f} um")
        if "inside_predicted_95pct" in pe:
            lines.append(f"  inside the predicted 95 % region: {pe['inside_predicted_95pct'] * 100:.1f} % of points")
    if "positioning" in r:
        lines.append(f"positioning (approach start vs target): mean {r['positioning']['mean_error_um']:.2f} um, "
                     f"max {r['positioning']['max_error_um']:.2f} um")
    tm = r["timing"]
    tpp = f"{tm['time_per_point_s']:.2f} s" if tm["time_per_point_s"] is not None else "-"
    lines.append(f"time: simulated {tm['sim_time_s']:.2f} s, wall {tm['wall_time_s']:.2f} s, "
                 f"real-time factor {tm['real_time_factor']:.2f}, time per point {tpp}")
    write_atomic(out / "report.txt", "\n".join([*lines, *text_lines]) + "\n")


def plot_job(res: JobResult, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    if res.n_points:
        m = res.measured * 1e3
        ax.scatter(m[:, 0], m[:, 1], m[:, 2], c="C0", s=18, label="measured ball centres")
        if np.all(np.isfinite(res.true)):
            tt = res.true * 1e3
            ax.scatter(tt[:, 0], tt[:, 1], tt[:, 2], c="C1", s=6, marker="x", label="true")
    if res.fit is not None:
        u, v = np.mgrid[0:2 * np.pi:30j, 0:np.pi / 2:10j]
        r = (res.fit.radius + res.fit.probe_radius_compensation) * 1e3
        c = res.fit.centre * 1e3
        ax.plot_wireframe(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v),
                          c[2] + r * np.cos(v), color="0.7", lw=0.5)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    if res.n_points:
        ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{res.controller}: {res.n_points}/{res.n_targets} points")
    ax2 = fig.add_subplot(1, 2, 2)
    if res.fit is not None:
        k = np.arange(1, res.n_points + 1)
        ax2.bar(k, res.fit.residuals * 1e6, color="C0", label="radial residual of the fit")
        if np.all(np.isfinite(res.true)) and np.all(np.isfinite(res.cov)):
            en = np.linalg.norm(res.errors, axis=1) * 1e6
            s = np.sqrt(np.trace(res.cov, axis1=1, axis2=2)) * 1e6
            ax2.plot(k, en, "o", color="C1", ms=4, label="|measured - true|")
            ax2.plot(k, 2 * s, "_", color="C3", ms=10, label="2 sigma_vol (predicted)")
        ax2.set_xlabel("point")
        ax2.set_ylabel("[um]")
        ax2.set_title(f"radius error {res.radius_error * 1e6:+.3f} um, form {res.form_error * 1e6:.3f} um")
        ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def camera_for(machine):
    """(camera position, target) [m] framing the machine and its work envelope.

    Target: the envelope centre; the camera in front, to the right of and above it, about
    two envelope edges away: the envelope fills a third of the view, the workpieces and
    the stylus are readable and the beams lead up towards the pivots (zoom out for them).
    """
    c = np.asarray(machine.envelope_centre, float)
    s = float(machine.envelope_size)
    return c + s * np.array([1.2, -1.8, 1.0]), c.copy()


def frame_view(meshcat, machine):
    """Meshcat's camera on the envelope centre and the ground grid off (the grid is at z = 0, the
    pivots' height, with the machine hanging below it). Used by the replay and the panel."""
    cam, target = camera_for(machine)
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    meshcat.SetCameraPose(cam, target)


def write_replay(parts: JobParts, res: JobResult, path: Path, logs):
    """Self-contained Meshcat HTML replay: beams, pivots, probe ball, workpiece, points.

    ``logs`` = (times (M,), tips (3, M), carriage heights (3, M)) sampled at 20 Hz.
    Each measured point appears at the time it was taken.
    """
    from pydrake.geometry import Cylinder, Meshcat, Rgba, Sphere
    from pydrake.math import RigidTransform, RotationMatrix

    machine = parts.machine
    g = parts.geometry
    times, tips, cars = logs
    meshcat = Meshcat()
    frame_view(meshcat, machine)
    meshcat.SetObject("workpiece", Sphere(g.true_radius), Rgba(0.7, 0.7, 0.75, 0.6))
    meshcat.SetTransform("workpiece", RigidTransform(g.true_centre))
    meshcat.SetObject("tip", Sphere(machine.probe.stylus_ball_radius), Rgba(0.9, 0.2, 0.1, 1.0))
    for i in range(3):
        meshcat.SetObject(f"pivot/{i}", Sphere(0.006), Rgba(0.2, 0.2, 0.8, 1.0))
    recording = meshcat.StartRecording(frames_per_second=20.0, set_visualizations_while_recording=False)
    del recording
    point_t = [float(r[1]) for r in parts.logger.rows] if parts.logger is not None else []
    for i, p in enumerate(res.measured):
        meshcat.SetObject(f"points/{i}", Sphere(0.0004), Rgba(0.1, 0.7, 0.1, 1.0))
        meshcat.SetTransform(f"points/{i}", RigidTransform(p))
        meshcat.SetProperty(f"points/{i}", "visible", False, 0.0)
        if i < len(point_t):
            meshcat.SetProperty(f"points/{i}", "visible", True, point_t[i])
    # The beams are rigid bars of fixed length from the tip through the runner blocks.
    beam = float(machine.leg_max) + 0.02
    for i in range(3):
        meshcat.SetObject(f"beam/{i}", Cylinder(0.003, beam), Rgba(0.6, 0.6, 0.6, 1.0))
    for k, t in enumerate(times):
        tip = tips[:, k]
        P = K.pivot_points(machine, cars[:, k][None])[0]
        meshcat.SetTransform("tip", RigidTransform(tip), float(t))
        for i in range(3):
            meshcat.SetTransform(f"pivot/{i}", RigidTransform(P[i]), float(t))
            u = (P[i] - tip) / np.linalg.norm(P[i] - tip)
            R = RotationMatrix.MakeFromOneVector(u, 2)
            meshcat.SetTransform(f"beam/{i}", RigidTransform(R, tip + 0.5 * beam * u), float(t))
    meshcat.StopRecording()
    meshcat.PublishRecording()
    Path(path).write_text(meshcat.StaticHtml())
