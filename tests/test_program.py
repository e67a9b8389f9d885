"""Measurement programs on the executor: accuracy with ideal components, refusal before motion,
and the executor's commands (Stop, Abort, faults, ClearFault, GoTo, SetProbingParams)."""
import copy
import csv

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from diagrams.program import load_program, validate_program
from diagrams.program_run import run_program
from diagrams.scenario import load_scenario
from systems import commands as C

IDEAL = ["components.ideal=true", "plant=kinematic"]


def _eval(res, name):
    return next(e for e in res.evaluations if e.name == name)


# --------------------------------------------------------------------------- accuracy (ideal components)
def test_ring_gauge_ideal_within_a_tenth_of_a_micrometre(tmp_path):
    prog = load_program("ring_gauge")
    res = run_program(prog, load_scenario(None, IDEAL), tmp_path)
    assert res.ok, res.fault
    ring = prog.part.workpieces[0]
    d = _eval(res, "bore_diameter")
    assert abs(d.value - 2 * ring.radius) < 0.1e-6  # the true bore, not the fit of itself
    assert d.verdict == "pass"
    assert 0 <= _eval(res, "bore_roundness").value < 0.2e-6
    assert 0 <= _eval(res, "top_flatness").value < 0.2e-6
    bore = next(f for f in res.features if f.name == "bore")
    centre = np.asarray(prog.part.position) + ring.position
    assert np.linalg.norm(np.asarray(bore.fit.point)[:2] - centre[:2]) < 0.1e-6
    # every point on disk as measured, and the per-feature files
    rows = list(csv.DictReader((tmp_path / "points.csv").open()))
    assert len(rows) == 14 and [int(r["point"]) for r in rows] == list(range(1, 15))
    assert len(list(csv.DictReader((tmp_path / "points_bore.csv").open()))) == 8
    assert (tmp_path / "features.csv").exists() and (tmp_path / "report.json").exists()


def test_gauge_block_length_and_parallelism_ideal(tmp_path):
    prog = load_program("gauge_block")
    res = run_program(prog, load_scenario(None, IDEAL), tmp_path)
    assert res.ok, res.fault
    block = prog.part.workpieces[0]
    assert abs(_eval(res, "length").value - block.size[0]) < 0.1e-6
    assert 0 <= _eval(res, "parallelism").value < 0.2e-6


# --------------------------------------------------------------------------- refused before motion
def _ring():
    return load_program("ring_gauge")


def _mutate(fn):
    p = _ring()
    fn(p)
    return p


BAD = [
    ("unknown feature", lambda p: setattr(p.features[0], "kind", "blob"), ["features[0].kind", "blob"]),
    ("unknown evaluation", lambda p: setattr(p.evaluations[0], "kind", "wobble"), ["evaluations[0].kind", "wobble"]),
    ("missing tolerance", lambda p: setattr(p.evaluations[0], "tolerance", []), ["evaluations[0].tolerance"]),
    ("millimetres", lambda p: setattr(p.part.workpieces[0], "position", [0.0, 0.0, 12.0]),
     ["part.workpieces[0].position[2]", "12.0", "millimetres"]),
    ("units", lambda p: setattr(p, "units", "mm"), ["units", "mm"]),
    ("too few points", lambda p: setattr(p.features[0], "n_points", 2), ["features[0].n_points", "2", "at least 3"]),
    ("evaluation of a missing feature", lambda p: setattr(p.evaluations[0], "features", ["nothere"]),
     ["evaluations[0].features", "nothere"]),
    ("form of the wrong feature", lambda p: setattr(p.evaluations[1], "kind", "flatness"),
     ["evaluations[1].kind", "flatness"]),
]


@pytest.mark.parametrize("what,mutate,words", BAD, ids=[b[0] for b in BAD])
def test_bad_programs_name_the_field_and_value(what, mutate, words):
    with pytest.raises(ValueError) as e:
        validate_program(_mutate(mutate))
    for w in words:
        assert w in str(e.value), (what, str(e.value))


@pytest.mark.parametrize("what,points,words", [
    ("outside the envelope", [[0.0, 0.0, 0.080, 0, 0, 1]], ["outside", "work envelope"]),
    ("touched from below", [[0.0, 0.0, -0.005, 0, 0, -1]], ["downward-facing"]),
    ("inside the part", [[0.017, 0.0, 0.0, 0, 0, 1]], ["no safe path"]),  # in the ring's wall
])
def test_unreachable_or_colliding_points_are_refused_before_motion(tmp_path, what, points, words):
    """A user point the probe cannot reach, or whose path crosses the part, is refused with the
    point named, before a diagram is built (no points file appears)."""
    p = _ring()
    p.features = [copy.deepcopy(p.features[0])]
    p.features[0].kind, p.features[0].name, p.features[0].points = "point", "p", points
    p.evaluations = []
    with pytest.raises(ValueError) as e:
        run_program(p, load_scenario(None, IDEAL), tmp_path)
    for w in words:
        assert w in str(e.value), str(e.value)
    assert "feature 'p' point 1" in str(e.value) or "features[0].points[0]" in str(e.value)
    assert not (tmp_path / "points.csv").exists()


# --------------------------------------------------------------------------- the executor's commands
def _job(tmp_path, queue, n=3):
    from diagrams import job as J

    sc = load_scenario(None, IDEAL + [f"job.n_points={n}"])
    parts = J.build_job_diagram(sc, tmp_path, queue=queue)
    sim = Simulator(parts.diagram)
    sim.Initialize()
    ctx = sim.get_mutable_context()
    return parts, sim, ctx, parts.controller.GetMyContextFromRoot(ctx)


def _advance_until(sim, parts, cctx, pred, t_max=120.0, dt=0.05):
    while sim.get_context().get_time() < t_max:
        sim.AdvanceTo(sim.get_context().get_time() + dt)
        if pred(parts.controller.state(cctx)):
            return True
    return False


def _motors_idle(parts, ctx):
    st = parts.station.GetOutputPort("motors.status").Eval(parts.station.GetMyContextFromRoot(ctx))
    return bool(np.all(st == 0))


def test_stop_during_a_ptmeas_stops_the_stages_and_cancels_the_queue(tmp_path):
    queue = C.CommandQueue()
    parts, sim, ctx, cctx = _job(tmp_path, queue)
    assert _advance_until(sim, parts, cctx, lambda s: len(s.points) == 1 and s.mode.name == "APPROACH")
    stop = queue.put(C.Stop())
    # drained at the source's next tick, acted on at the executor's next one: stop asserted at once
    t0 = sim.get_context().get_time()
    stopped_at = None
    while stopped_at is None and sim.get_context().get_time() < t0 + 0.1:
        sim.AdvanceTo(sim.get_context().get_time() + 0.005)
        if parts.controller.GetOutputPort("motors.stop").Eval(cctx)[0] == 1.0:
            stopped_at = sim.get_context().get_time()
    assert stopped_at is not None and stopped_at - t0 <= 2 * parts.controller.period + 1e-9
    s = parts.controller.state(cctx)
    events = {(e.id, e.status): e for e in s.events}
    assert (2, "failed") in events and "stopped by Stop" in events[(2, "failed")].reason
    assert (3, "failed") in events and "cancelled" in events[(3, "failed")].reason
    assert (stop.id, "done") in events
    sim.AdvanceTo(sim.get_context().get_time() + 1.0)
    s = parts.controller.state(cctx)
    assert s.mode.name == "IDLE" and _motors_idle(parts, ctx)
    parts.diagram.ForcedPublish(ctx)
    rows = list(csv.DictReader((tmp_path / "points.csv").open()))
    assert len(rows) == len(s.points) == 1  # every point measured before the stop is on disk
    # the executor takes commands again after a Stop
    here = np.asarray(s.points[0].tip) + [0.0, 0.0, 0.004]
    g = queue.put(C.GoTo(tip=tuple(here)))
    assert _advance_until(sim, parts, cctx, lambda s: any(e.id == g.id and e.status == "done" for e in s.events),
                          t_max=sim.get_context().get_time() + 30)


def test_abort_faults_commands_fail_until_clear_fault(tmp_path):
    queue = C.CommandQueue()
    parts, sim, ctx, cctx = _job(tmp_path, queue, n=2)
    assert _advance_until(sim, parts, cctx, lambda s: s.mode.name == "TRANSIT")
    queue.put(C.Abort())
    sim.AdvanceTo(sim.get_context().get_time() + 0.05)
    s = parts.controller.state(cctx)
    assert s.mode.name == "FAULT" and "aborted by Abort" in s.fault
    assert parts.controller.GetOutputPort("motors.stop").Eval(cctx)[0] == 1.0
    late = queue.put(C.GoTo(tip=(0.0022, 0.0001, -0.300)))
    sim.AdvanceTo(sim.get_context().get_time() + 0.05)
    ev = [e for e in parts.controller.state(cctx).events if e.id == late.id]
    assert ev[-1].status == "failed" and "fault state" in ev[-1].reason and "ClearFault" in ev[-1].reason
    clear = queue.put(C.ClearFault())
    assert _advance_until(sim, parts, cctx, lambda s: s.mode.name == "IDLE",
                          t_max=sim.get_context().get_time() + 5)
    assert any(e.id == clear.id and e.status == "done" for e in parts.controller.state(cctx).events)
    assert parts.controller.GetOutputPort("motors.stop").Eval(cctx)[0] == 0.0


def test_goto_into_a_workpiece_is_refused_before_motion(tmp_path):
    queue = C.CommandQueue()
    parts, sim, ctx, cctx = _job(tmp_path, queue, n=1)
    assert _advance_until(sim, parts, cctx, lambda s: s.mode.name == "IDLE" and not s.pending and s.cmd is None)
    z_before = parts.controller.GetOutputPort("motors.position_command").Eval(cctx).copy()
    centre = np.asarray(parts.station.scenario.workpieces[0].position)
    bad = queue.put(C.GoTo(tip=tuple(centre + [0.0, 0.0, 0.010])))  # 10 mm above the centre: inside the sphere
    sim.AdvanceTo(sim.get_context().get_time() + 0.1)
    s = parts.controller.state(cctx)
    ev = [e for e in s.events if e.id == bad.id]
    assert ev[-1].status == "failed" and "refused before motion" in ev[-1].reason, ev
    assert s.mode.name == "FAULT"
    np.testing.assert_array_equal(parts.controller.GetOutputPort("motors.position_command").Eval(cctx), z_before)


def test_set_probing_params_is_checked_and_applied(tmp_path):
    queue = C.CommandQueue()
    parts, sim, ctx, cctx = _job(tmp_path, queue, n=1)
    bad = queue.put(C.SetProbingParams(values=(("approach_speed", 1.0),)))
    unknown = queue.put(C.SetProbingParams(values=(("wobble", 1.0),)))
    good = queue.put(C.SetProbingParams(values=(("retract_distance", 3e-3),)))
    assert _advance_until(sim, parts, cctx, lambda s: any(e.id == good.id and e.status != "queued" and
                                                          e.status != "running" for e in s.events), t_max=60)
    s = parts.controller.state(cctx)
    last = {e.id: e for e in s.events}
    assert last[bad.id].status == "failed" and "approach_speed" in last[bad.id].reason
    assert last[unknown.id].status == "failed" and "wobble" in last[unknown.id].reason
    assert last[good.id].status == "done" and s.job.retract_distance == 3e-3


# --------------------------------------------------------------------------- on the hardware station
BORE4 = """
name: bore4
units: m
part:
  position: [0.0022, 0.0001, -0.3350]
  workpieces:
    - {name: ring, kind: ring, position: [0, 0, 0], radius: 0.0125, size: [0.045, 0.0, 0.010]}
features:
  - {name: bore, kind: circle, workpiece: ring, inside: true, n_points: 4}
evaluations:
  - {name: bore_diameter, kind: diameter, features: [bore], nominal: 0.025, tolerance: [-0.0002, 0.0002]}
"""


@pytest.mark.slow
def test_program_through_sim_backed_emulators_matches_simulation(tmp_path):
    """The same program on the hardware station (emulators backed by the simulated machine, in real
    time) and on the simulated station: the same result within the error model, every point on disk."""
    from diagrams.program_run import scenario_with_part
    from hw_interface.sim_backends import start_emulators

    path = tmp_path / "bore4.yaml"
    path.write_text(BORE4)
    prog = load_program(path)
    sc = load_scenario(None, ["plant=kinematic"])
    sim = run_program(prog, sc, tmp_path / "sim")
    assert sim.ok, sim.fault
    with start_emulators(scenario_with_part(sc, prog), backed_by_sim=True, homed=True) as emu:
        hw = run_program(load_program(path), sc, tmp_path / "hw", hardware=True, urls=emu.urls, truth=emu.truth)
    assert hw.ok, hw.fault
    rows = list(csv.DictReader((tmp_path / "hw" / "points.csv").open()))
    assert len(rows) == 4 and all(r["true_x_mm"] for r in rows)  # the emulators' truth reached the logger
    assert hw.report["hardware"]["stages_final"] and hw.report["hardware"]["cause"] == ""
    # The two results differ by less than 3 combined task-specific standard uncertainties (a few um).
    # (Before the adapter's dead reckoning used the speed sent with each Move, the slow touch's
    # reported positions ran ahead of the stages and the points were 20-70 um off.)
    d_sim, d_hw = _eval(sim, "bore_diameter"), _eval(hw, "bore_diameter")
    assert abs(d_hw.value - d_sim.value) <= 3 * np.hypot(d_hw.u, d_sim.u), (d_hw.value, d_sim.value, d_hw.u)
    for a, b in zip(hw.features[0].measured, sim.features[0].measured):  # point by point, within 10 um
        assert np.linalg.norm(a - b) < 10e-6, (a - b) * 1e6


def test_points_are_never_overwritten_and_resume_checks_the_setup(tmp_path):
    """A second run into a folder with points is refused; --resume keeps the points on disk (a truncated
    row or a changed program is refused with the reason) and measures only the rest."""
    prog = load_program("gauge_block")
    for f in prog.features:
        f.n_points = 3
    sc = load_scenario(None, IDEAL)
    full = run_program(prog, sc, tmp_path / "full")
    assert full.ok
    with pytest.raises(ValueError, match="holds 6 measured points.*--resume"):
        run_program(prog, sc, tmp_path / "full")
    # an interrupted run: the first 4 points on disk (the last one cut short first)
    part = tmp_path / "part"
    part.mkdir()
    lines = (tmp_path / "full" / "points.csv").read_text().splitlines()
    (part / "manifest.json").write_text((tmp_path / "full" / "manifest.json").read_text())
    (part / "points.csv").write_text("\n".join(lines[:4] + [lines[4][:30]]) + "\n")
    with pytest.raises(ValueError, match="row 4 is incomplete"):
        run_program(prog, sc, part, resume=True)
    (part / "points.csv").write_text("\n".join(lines[:5]) + "\n")
    other = load_program("gauge_block")
    with pytest.raises(ValueError, match="changed since the points were measured"):
        run_program(other, sc, part, resume=True)
    slower = load_scenario(None, IDEAL + ["job.approach_speed=0.5e-3"])  # the same program, another setup
    with pytest.raises(ValueError, match="scenario_hash"):
        run_program(prog, slower, part, resume=True)
    res = run_program(prog, sc, part, resume=True)
    assert res.ok, res.fault
    rows = list(csv.DictReader((part / "points.csv").open()))
    assert [int(r["point"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert rows[:4] == list(csv.DictReader((tmp_path / "full" / "points.csv").open()))[:4]  # kept as they were
    assert abs(_eval(res, "length").value - _eval(full, "length").value) < 0.05e-6
