"""``microcmm calibrate``: identify the machine's parameters from master-CMM poses (Ch. 6)."""
import json
from pathlib import Path

import numpy as np

from analysis import identification as I
from analysis.machine import dump_machine, load_machine
from diagrams.csv_io import read_columns, write_table

COLS = ["za_mm", "zb_mm", "zc_mm", "ra_mm", "rb_mm", "rc_mm", "x_mm", "y_mm", "z_mm"]


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="identify pivot lines, beam angles, dead distances and stage offsets",
                       description="Least-squares identification from poses at which the stage readings "
                       "(za_mm..), the laser readings (ra_mm..) and the tip measured by a master CMM (x_mm..) "
                       "were recorded. Writes report.json (parameters with standard uncertainties, "
                       "correlations, residuals) and calibrated_machine.yaml. --simulate N runs the same on "
                       "synthetic poses of a perturbed machine and reports how well the truth is recovered.")
    p.add_argument("--preset", default="thesis_prototype", help="nominal machine (preset or YAML)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help=f"CSV with columns {','.join(COLS)}")
    src.add_argument("--simulate", type=int, metavar="N", help="synthesize N poses of a perturbed machine")
    p.add_argument("--sigma-tip-um", type=float, default=2.0, help="master CMM standard uncertainty per axis [um]")
    p.add_argument("--sigma-laser-um", type=float, default=20.0, help="laser reading standard uncertainty [um]")
    p.add_argument("--free-slopes", action="store_true", help="also identify the pivot-line slopes h_i, n_i")
    p.add_argument("--seed", type=int, default=0, help="random seed for --simulate")
    p.add_argument("--out", default="out/calibrate", help="output directory")
    p.set_defaults(func=run)


def run(args) -> int:
    for name in ("sigma_tip_um", "sigma_laser_um"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name.replace('_', '-')} = {getattr(args, name)} must be > 0")
    nominal = load_machine(args.preset)
    st, sl = args.sigma_tip_um * 1e-6, args.sigma_laser_um * 1e-6
    truth = None
    if args.simulate is not None:
        rng = np.random.default_rng(args.seed)
        p_true = I.pack(nominal)
        for k, n in enumerate(I.PARAM_NAMES):  # Table 6 magnitudes as the unknown deviations
            half = {"g": 50e-6, "m": 50e-6, "b": np.radians(0.05), "d": 110e-6, "o": 250e-6}.get(n[0], 0.0)
            p_true[k] += rng.uniform(-half, half)
        truth = p_true
        data = I.synthesize(I.unpack(nominal, p_true), args.simulate, seed=args.seed + 1,
                            sigma_tip=st, sigma_laser=sl)
    else:
        a = read_columns(args.data, COLS) * 1e-3
        data = I.CalibrationData(stage=a[:, 0:3], laser=a[:, 3:6], tip=a[:, 6:9])
    fix = () if args.free_slopes else ("h_a", "h_b", "h_c", "n_a", "n_b", "n_c")
    res = I.calibrate(nominal, data, sigma_tip=st, sigma_laser=sl, fix=fix)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    units = ["m" if not n.startswith(("h_", "n_", "beta")) else ("rad" if n.startswith("beta") else "-")
             for n in I.PARAM_NAMES]
    table = {"parameter": list(I.PARAM_NAMES), "unit": units, "nominal": I.pack(nominal).tolist(),
             "identified": res.params.tolist(), "std_uncertainty": res.sigma.tolist()}
    if truth is not None:
        table["truth"] = truth.tolist()
        table["error"] = (res.params - truth).tolist()
    write_table(out / "parameters.csv", table)
    report = {
        "poses": len(data.tip), "fixed": res.fixed, "condition_number": res.condition_number,
        "residual_rms_tip_um": res.residual_rms_tip * 1e6, "residual_rms_rigidity_um": res.residual_rms_angle * 1e6,
        "stage_offsets_mm": (res.params[18:21] * 1e3).tolist(),
        "note": "pivot height = stage reading + stage offset (pivot_lines[i].o in calibrated_machine.yaml)",
        "parameters": {n: {"identified": float(v), "std_uncertainty": float(s)}
                       for n, v, s in zip(I.PARAM_NAMES, res.params, res.sigma)},
    }
    if truth is not None:
        free = res.sigma > 0
        z = (res.params - truth)[free] / res.sigma[free]
        report["recovery"] = {"max_abs_normalised_error": float(np.abs(z).max()),
                              "rms_normalised_error": float(np.sqrt(np.mean(z**2)))}
    (out / "report.json").write_text(json.dumps(report, indent=2))
    res.machine.name = f"{nominal.name}_calibrated"
    res.machine.description = f"{nominal.name} identified from {len(data.tip)} poses (microcmm calibrate)"
    (out / "calibrated_machine.yaml").write_text(dump_machine(res.machine))
    print(f"{len(data.tip)} poses: tip residual {report['residual_rms_tip_um']:.2f} um rms, "
          f"rigidity residual {report['residual_rms_rigidity_um']:.2f} um rms, condition {res.condition_number:.0f}")
    for n, v, s in zip(I.PARAM_NAMES, res.params, res.sigma):
        if s > 0:
            scale, unit = (np.degrees(1), "deg") if n.startswith("beta") else (1e3, "mm")
            print(f"  {n:8s} {v * scale:12.5f} {unit} +- {s * scale:.5f}")
    if truth is not None:
        print(f"recovery: worst |error|/sigma = {report['recovery']['max_abs_normalised_error']:.2f}, "
              f"rms {report['recovery']['rms_normalised_error']:.2f}")
    print(f"-> {out}/report.json, parameters.csv, calibrated_machine.yaml")
    return 0
