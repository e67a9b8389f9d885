"""Measured points are never overwritten, and a resume continues only the same run (diagrams/run_folder.py)."""
import csv

import pytest

from diagrams.hardware_job import run_hardware_job
from diagrams.job import run_job
from diagrams.scenario import load_scenario

SHORT = ["plant=kinematic", "components.ideal=true", "job.n_points=3"]
FAKE = {"motors": "socket://127.0.0.1:9", "laser_a": "socket://127.0.0.1:9", "laser_b": "socket://127.0.0.1:9",
        "laser_c": "socket://127.0.0.1:9", "probe": "socket://127.0.0.1:9"}


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "sim"
    res = run_job(load_scenario(None, SHORT), out_dir=out)
    assert res.ok and res.out_dir == out
    return out


def test_a_second_simulation_writes_a_new_folder_and_keeps_the_points(measured):
    before = (measured / "points.csv").read_text()
    res = run_job(load_scenario(None, SHORT), out_dir=measured)
    assert res.out_dir == measured.with_name("sim.2") and "kept" in res.report["note"]
    assert (measured / "points.csv").read_text() == before
    assert len(list(csv.DictReader((res.out_dir / "points.csv").open()))) == 3


def test_measure_refuses_a_folder_with_points_without_resume(measured):
    with pytest.raises(ValueError, match="holds 3 measured points.*--resume"):
        run_hardware_job(load_scenario(None, SHORT), measured, urls=FAKE)


@pytest.mark.parametrize("what,overrides,words", [
    ("n_points changed", ["job.n_points=2"], ["points_planned changed"]),
    ("the sphere moved", ["workpieces.0.position=[0.0032, 0.0001, -0.33]"], ["sphere_centre_um changed"]),
])
def test_resume_refuses_another_setup_before_any_io(measured, what, overrides, words):
    with pytest.raises(ValueError) as e:
        run_hardware_job(load_scenario(None, SHORT + overrides), measured, urls=FAKE, resume=True)
    for w in words:
        assert w in str(e.value), str(e.value)


def test_resume_refuses_a_truncated_row(measured, tmp_path):
    out = tmp_path / "cut"
    out.mkdir()
    lines = (measured / "points.csv").read_text().splitlines()
    (out / "points.csv").write_text("\n".join(lines[:2] + [lines[2][:40]]) + "\n")
    (out / "manifest.json").write_text((measured / "manifest.json").read_text())
    with pytest.raises(ValueError, match="row 2 is incomplete"):
        run_hardware_job(load_scenario(None, SHORT), out, urls=FAKE, resume=True)
    assert (out / "points.csv").read_text().splitlines()[:2] == lines[:2]  # nothing was touched


@pytest.mark.parametrize("cut", ["late", "no_newline", "short"])
def test_resume_refuses_a_row_cut_late(measured, tmp_path, cut):
    """A last row cut after its last numeric column (the 9 point fields intact) but before the end
    of the row: the row is refused (else the next append would join onto that line)."""
    from diagrams.run_folder import point_rows

    out = tmp_path / cut
    out.mkdir()
    text = (measured / "points.csv").read_text()
    lines = text.splitlines()
    header = lines[0].split(",")
    last = lines[-1]
    fields = last.split(",")
    if cut == "late":  # every column, the last one cut short, no newline
        body = last[:-1]
    elif cut == "no_newline":  # a complete row without its newline
        body = last
    else:  # cut after column 25 of len(header): the point fields numeric, the rest missing
        assert len(header) > 26
        body = ",".join(fields[:26]) + "\n"
    (out / "points.csv").write_text("\n".join(lines[:-1]) + "\n" + body)
    with pytest.raises(ValueError, match=f"row {len(lines) - 1} is incomplete"):
        point_rows(out / "points.csv")


def test_reports_are_written_atomically(measured, tmp_path, monkeypatch):
    """A cut between writing the reports and their rename (fsync fails) leaves the previous
    report.json and report.txt whole (diagrams/job_report.py: write_reports)."""
    import json
    import shutil

    from diagrams import run_folder
    from diagrams.job_report import write_reports

    out = tmp_path / "rep"
    shutil.copytree(measured, out)
    before = {n: (out / n).read_text() for n in ("report.json", "report.txt")}

    class Res:  # the report of the run on disk, changed
        report = {**json.loads(before["report.json"]), "note": "a newer report"}

    def cut(fd):
        raise OSError("power cut before the rename")

    monkeypatch.setattr(run_folder.os, "fsync", cut)
    with pytest.raises(OSError, match="power cut"):
        write_reports(Res(), out)
    monkeypatch.undo()
    assert {n: (out / n).read_text() for n in before} == before
    write_reports(Res(), out)
    assert json.loads((out / "report.json").read_text())["note"] == "a newer report"


def test_the_manifest_holds_the_scenario_hash_and_versions(measured, tmp_path):
    """Resume refuses another scenario (any field but the device URLs: here the stage speed, which no
    other manifest field shows) naming the scenario hash; a different software version only warns."""
    import json
    import shutil

    from diagrams import run_folder as RF

    man = json.loads((measured / "manifest.json").read_text())
    assert man["scenario_hash"] == RF.scenario_hash(load_scenario(None, SHORT))
    assert set(man["versions"]) == {"microcmm", "drake", "numpy"}
    with pytest.raises(ValueError, match="scenario changed.*scenario_hash"):
        run_hardware_job(load_scenario(None, SHORT + ["devices.motors.speed=0.002"]), measured, urls=FAKE,
                         resume=True)
    # the device URLs are not part of the hash
    moved = load_scenario(None, SHORT)
    moved.hardware = dict(FAKE)
    assert RF.scenario_hash(moved) == man["scenario_hash"]
    out = tmp_path / "old_numpy"
    shutil.copytree(measured, out)
    old = {**man, "versions": {**man["versions"], "numpy": "1.0.0"}}
    (out / "manifest.json").write_text(json.dumps(old))
    warnings = RF.check_manifest(out, man)
    assert len(warnings) == 1 and "versions changed" in warnings[0] and "1.0.0" in warnings[0], warnings
