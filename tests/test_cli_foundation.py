"""The command line: preset, kinematics, workspace (run in-process through main())."""
import csv
import json

import numpy as np
import pytest

from analysis.machine import load_machine
from diagrams.cli import main


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_preset_list_and_show(capsys):
    assert main(["preset", "list"]) == 0
    out = capsys.readouterr().out
    assert "thesis_prototype" in out and "recommended" in out
    assert main(["preset", "show", "thesis_prototype"]) == 0
    out = capsys.readouterr().out
    assert "pivot_lines:" in out and "dead_distance:" in out


def test_kinematics_ik_then_fk_round_trip_through_csv(tmp_path):
    m = load_machine("thesis_prototype")
    c = np.asarray(m.envelope_centre) * 1e3
    pts = tmp_path / "pts.csv"
    pts.write_text("x_mm,y_mm,z_mm\n" + "\n".join(
        f"{c[0] + dx},{c[1] + dy},{c[2] + dz}" for dx, dy, dz in [(0, 0, 0), (40, -30, 20), (-50, 50, -50)])
        + "\n0,0,-700\n")
    ik_out = tmp_path / "ik.csv"
    assert main(["kinematics", "ik", "--points", str(pts), "--out", str(ik_out)]) == 0
    rows = _rows(ik_out)
    assert [r["reachable"] for r in rows] == ["true", "true", "true", "false"]
    assert rows[3]["reason"]  # names the violated limit
    stages = tmp_path / "st.csv"
    stages.write_text("za_mm,zb_mm,zc_mm\n" + "\n".join(
        f"{r['za_mm']},{r['zb_mm']},{r['zc_mm']}" for r in rows[:3]) + "\n")
    fk_out = tmp_path / "fk.csv"
    assert main(["kinematics", "fk", "--stages", str(stages), "--out", str(fk_out)]) == 0
    back = _rows(fk_out)
    for r_in, r_out in zip(rows[:3], back):
        for k in ("x_mm", "y_mm", "z_mm"):
            assert float(r_out[k]) == pytest.approx(float(r_in[k]), abs=1e-6)  # CSV keeps 9 digits


def test_bad_csv_is_a_clear_error(tmp_path, capsys):
    pts = tmp_path / "pts.csv"
    pts.write_text("x_mm,y_mm\n1,2\n")
    assert main(["kinematics", "ik", "--points", str(pts), "--out", str(tmp_path / "o.csv")]) == 2
    assert "missing column(s) ['z_mm']" in capsys.readouterr().err
    pts.write_text("x_mm,y_mm,z_mm\n1,2,abc\n")
    assert main(["kinematics", "ik", "--points", str(pts), "--out", str(tmp_path / "o.csv")]) == 2
    assert "'z_mm' = 'abc' is not a number" in capsys.readouterr().err


def test_workspace_writes_figures_and_summary(tmp_path):
    assert main(["workspace", "--out", str(tmp_path), "--step-mm", "20"]) == 0
    summary = json.loads((tmp_path / "workspace.json").read_text())
    assert summary["envelope"]["fits"] is True
    assert summary["largest_cube"]["edge_mm"] >= 80
    assert (tmp_path / "workspace_views.png").stat().st_size > 10_000
    assert (tmp_path / "workspace_tilt_conditioning.png").stat().st_size > 10_000


def test_every_subcommand_has_help(capsys):
    for cmd in (["preset"], ["kinematics"], ["workspace"], ["bench"]):
        with pytest.raises(SystemExit) as e:
            main(cmd + ["--help"])
        assert e.value.code == 0
        assert "usage: microcmm" in capsys.readouterr().out
