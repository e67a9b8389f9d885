"""Workspace figures (top, front, side views with the envelope; tilt and
conditioning maps) and the JSON summary. Matplotlib with the Agg backend."""
import json
from pathlib import Path

import numpy as np

from analysis import workspace as W
from analysis.machine import Machine


def summarize(machine: Machine, grid: W.WorkspaceGrid) -> dict:
    step = float(grid.axes[0][1] - grid.axes[0][0])
    edge, centre = W.largest_cube(grid)
    env = W.check_envelope(machine)
    centres = W.envelope_centres(grid, machine.envelope_size)
    pts = np.argwhere(grid.reachable)
    xyz = np.column_stack([grid.axes[d][pts[:, d]] for d in range(3)]) if len(pts) else np.zeros((0, 3))
    tilt = grid.tilt[grid.reachable]
    gain = grid.leg_gain[grid.reachable]
    gseq = grid.leg_gain_sequential[grid.reachable]
    counts = {k: int(v.sum()) for k, v in grid.violated.items()}
    return {
        "machine": machine.name,
        "grid_step_mm": step * 1e3,
        "grid_points": int(grid.reachable.size),
        "reachable_points": int(grid.reachable.sum()),
        "reachable_volume_cm3": float(grid.reachable.sum() * step**3 * 1e6),
        "bounds_mm": {"min": (xyz.min(0) * 1e3).tolist(), "max": (xyz.max(0) * 1e3).tolist()} if len(xyz) else None,
        "points_violating_mm_grid": counts,
        "largest_cube": {"edge_mm": edge * 1e3, "edge_resolution_mm": step * 1e3,
                          "centre_mm": (np.asarray(centre) * 1e3).tolist()},
        "envelope": {
            "edge_mm": env["edge_m"] * 1e3,
            "centre_mm": (np.asarray(env["centre_m"]) * 1e3).tolist(),
            "fits": env["fits"],
            "fraction_reachable": env["fraction_reachable"],
            "violated_limits": env["violated_limits"],
            "max_tilt_deg": float(np.degrees(env["max_tilt_rad"])),
            "max_tip_motion_per_leg_error_um_per_um": env["max_leg_gain"],
            "stage_range_mm": (np.asarray(env["stage_range_m"]) * 1e3).tolist() if env["stage_range_m"] else None,
            "leg_range_mm": (np.asarray(env["leg_range_m"]) * 1e3).tolist() if env["leg_range_m"] else None,
            "admissible_centres": len(centres),
            "admissible_centre_box_mm": {"min": (centres.min(0) * 1e3).tolist(),
                                         "max": (centres.max(0) * 1e3).tolist()} if len(centres) else None,
        },
        "tilt_deg_over_workspace": {"max": float(np.degrees(tilt.max())), "median": float(np.degrees(np.median(tilt)))}
        if len(tilt) else None,
        "tip_motion_per_leg_error_um_per_um": {"min": float(gain.min()), "median": float(np.median(gain)),
                                                "max": float(gain.max())} if len(gain) else None,
        "tip_motion_per_leg_error_sequential_um_per_um": {
            "min": float(np.nanmin(gseq)), "median": float(np.nanmedian(gseq)),
            "p95": float(np.nanpercentile(gseq, 95))} if len(gseq) else None,
        "thesis_claims": {"envelope_100mm_fits": True, "max_tilt_deg": 14.0},
    }


def write_report(machine: Machine, grid: W.WorkspaceGrid, out_dir) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(machine, grid)
    (out / "workspace.json").write_text(json.dumps(summary, indent=2))
    xs, ys, zs = (a * 1e3 for a in grid.axes)
    R = grid.reachable
    c = np.asarray(machine.envelope_centre) * 1e3
    h = machine.envelope_size * 1e3 / 2
    views = [("top view (xy)", R.any(axis=2).T, xs, ys, (0, 1), "x [mm]", "y [mm]"),
             ("front view (xz)", R.any(axis=1).T, xs, zs, (0, 2), "x [mm]", "z [mm]"),
             ("side view (yz)", R.any(axis=0).T, ys, zs, (1, 2), "y [mm]", "z [mm]")]
    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    for ax, (title, img, a, b, (i, j), la, lb) in zip(axes, views):
        ax.pcolormesh(a, b, img, cmap="Blues", shading="nearest", vmin=0, vmax=1.5)
        ax.add_patch(plt.Rectangle((c[i] - h, c[j] - h), 2 * h, 2 * h, fill=False, ec="red", lw=2,
                                   label=f"{2 * h:.0f} mm envelope"))
        ax.set_title(f"{machine.name}: {title}")
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.set_aspect("equal")
    axes[0].plot(machine.G[:, 0] * 1e3, machine.G[:, 1] * 1e3, "k^", label="pivot lines")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "workspace_views.png", dpi=110)
    plt.close(fig)
    # Tilt and leg-error gain on the horizontal slice through the envelope centre.
    k = int(np.argmin(np.abs(zs - c[2])))
    from matplotlib.colors import LogNorm

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    panels = ((np.degrees(grid.tilt[:, :, k]).T, "probe tilt", "deg", None),
              (grid.leg_gain[:, :, k].T, "tip motion per 1 um leg error\n(trilateration: pivots measured)", "um",
               LogNorm(1, 300)),
              (grid.leg_gain_sequential[:, :, k].T, "tip motion per 1 um leg error\n(sequential: law of cosines, a fixed)",
               "um", LogNorm(1, 300)))
    for ax, (data, title, unit, norm) in zip(axes, panels):
        m = ax.pcolormesh(xs, ys, data, shading="nearest", norm=norm)
        fig.colorbar(m, ax=ax, label=unit)
        ax.add_patch(plt.Rectangle((c[0] - h, c[1] - h), 2 * h, 2 * h, fill=False, ec="red", lw=2))
        ax.set_title(f"{title}, z = {zs[k]:.0f} mm", fontsize=9)
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        ax.set_aspect("equal")
    fig.tight_layout()
    fig.savefig(out / "workspace_tilt_conditioning.png", dpi=110)
    plt.close(fig)
    return summary
