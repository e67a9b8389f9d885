"""The fault campaign (diagrams/fault_campaign.py, ``microcmm campaign faults``): its draw, its
table, and a short campaign through the sim-backed emulators (four kinds, the ones no other test
resumes: corrupt bytes, the probe stuck, an emulator killed, the client killed; 1-point jobs with
faster probing, about 20 s of real time per run on an idle machine). The 100-run campaign is the
command ``microcmm campaign faults``."""
import json

import numpy as np
import pytest

from diagrams import fault_campaign as FC
from hw_interface.emulation import parse_faults


def test_the_draw_covers_every_kind_with_valid_specs_and_times():
    rng = np.random.default_rng(0)
    plans = [FC.draw_fault(rng, 8.0) for _ in range(400)]
    assert {p.kind for p in plans} == set(FC.KINDS)
    for p in plans:
        assert 0.3 <= p.t <= 8.0
        if p.spec:
            parse_faults(p.spec)  # a valid spec of hw_interface/emulation.py
        else:
            assert p.target in ("zaber", "lasers", "probe", "client")


def test_the_table_counts_kinds_outcomes_and_resumes():
    def o(i, kind, outcome, resume):
        return FC.RunOutcome(i, {"kind": kind, "t": 1.0, "spec": "", "target": ""}, outcome, motors_ok=True,
                             points_ok=True, resume=resume)

    outs = [o(1, "mute", "FAULT", "DONE"), o(2, "mute", "DONE", "not needed"), o(3, "client_killed", "KILLED", "FAULT: x")]
    table = FC.outcome_table(outs).splitlines()
    assert table[1].split() == ["mute", "2", "1", "1", "0", "0", "1/1", "2/2"]
    assert table[2].split() == ["client_killed", "1", "0", "0", "1", "0", "0/1", "0/1"]
    assert table[-1].split() == ["all", "3", "1", "1", "1", "0", "1/2", "2/3"]


def test_bad_campaign_arguments_are_refused_naming_them(tmp_path):
    with pytest.raises(ValueError, match="runs must be >= 1, got 0"):
        FC.run_campaign(0, tmp_path)
    with pytest.raises(ValueError, match=r"unknown fault kind\(s\) \['melt'\]"):
        FC.run_campaign(1, tmp_path, kinds=["melt"])


def test_short_campaign_every_run_ends_defined_and_resumes(tmp_path):
    """Four of the nine kinds: those whose resume no other test checks (mute, stall, laser codes and the
    spurious trigger: tests/test_hw_end_to_end.py injects them, a dead stage with its resume; lost and
    corrupt bytes in a job that ends DONE: tests/test_zaber_link.py). 1-point jobs with faster probing
    (tests/probing.py), faults within the first 4 s of each run."""
    from probing import FAST_PROBING  # tests/probing.py

    kinds = ["corrupt", "probe_stuck", "emulator_killed", "client_killed"]
    outs = FC.run_campaign(len(kinds), tmp_path, seed=3, n_points=1, t_max=4.0, kinds=kinds, overrides=FAST_PROBING)
    doc = json.loads((tmp_path / "campaign.json").read_text())
    text = (tmp_path / "campaign.txt").read_text()
    print("\n" + text + "\n" + "\n".join(f"run {o.index} {o.fault['kind']}: {o.wall_s:.1f} s, {o.outcome}, "
                                         f"{o.points_on_disk} on disk / {o.points_logged} logged" for o in outs))
    assert [o.fault["kind"] for o in outs] == kinds and len(doc["runs"]) == len(kinds)
    for o in outs:
        assert o.error == "", (o.index, o.error)
        assert o.outcome in ("DONE", "FAULT", "KILLED"), (o.index, o.outcome, o.fault_text)
        assert o.motors_ok, (o.index, o.unconfirmed, o.fault_text)
        assert o.points_ok, (o.index, o.points_on_disk, o.points_logged)
        assert o.resume in ("not needed", "DONE"), (o.index, o.resume, o.resume_faults)
    killed = [o for o in outs if o.outcome == "KILLED"]
    # a killed client: its journal (systems/point_logger.py) gave the points it logged, unless the kill
    # fell between a row's begin and end records (then points_logged is -1 and the bounds were checked)
    for o in killed:
        assert o.points_logged in (o.points_on_disk, -1), (o.points_on_disk, o.points_logged)
    assert "all" in text and "resumed" in text


def test_the_points_journal_bounds_what_points_csv_must_hold(tmp_path):
    """systems/point_logger.py: "end N" last: exactly N rows; "begin N" last: N - 1 or N; no journal: None."""
    from systems.point_logger import journal_bounds

    j = tmp_path / "points.journal"
    assert journal_bounds(j) is None
    j.write_text("begin 1\nend 1\nbegin 2\nend 2\n")
    assert journal_bounds(j) == (2, 2)
    j.write_text("begin 1\nend 1\nbegin 2\n")
    assert journal_bounds(j) == (1, 2)
    j.write_text("begin 1\nend 1\nbeg")  # a record cut by the kill: the last whole one counts
    assert journal_bounds(j) == (1, 1)
