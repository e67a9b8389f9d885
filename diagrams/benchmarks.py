"""Benchmarks of the diagrams (``microcmm bench``: parts station, job, hardware_station).

* ``station_benchmarks``: real-time factors of the bare plant (held and moving)
  and of both simulated stations, side by side in one run;
* ``job_benchmarks``: the closed-loop job against the bare plant and the plant
  alone replaying the job's own inputs;
* ``hardware_station_benchmarks``: achieved real-time rate and event lateness of
  the hardware station against sim-backed emulators.

``MakeBarePlantDiagram`` (the plant alone, no Python systems) is the reference
every real-time factor is compared with.
"""
from __future__ import annotations

import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from analysis import stage_model as sm
from analysis.machine import load_machine
from diagrams.hardware_station import MakeHardwareStation
from diagrams.job import build_job_diagram, estimate_duration
from diagrams.scenario import Scenario, default_scenario, load_scenario
from diagrams.station import MakeStation
from hw_interface.sim_backends import start_emulators
from systems import plant as plant_builder
from systems.motors import TimeLinearCarriages


class BarePlantDiagram(Diagram):
    """The bare plant's Diagram with its ``parts`` (plant, scene_graph, handles)."""

    def __init__(self, builder: DiagramBuilder, parts: dict):
        super().__init__()
        builder.BuildInto(self)
        self.parts = parts


def MakeBarePlantDiagram(scenario, machine, z=None):
    """The plant alone (benchmark reference): carriages held by the PD at constant
    desired state, constant gravity feed-forward, no devices, no Python systems."""
    builder = DiagramBuilder()
    z = np.asarray(machine.reference_heights if z is None else z, dtype=float)
    plant, scene_graph, h, cfg, u0 = plant_builder.build_plant(builder, scenario, machine, z)
    xd = np.concatenate([cfg["carriage"], np.zeros(3)])
    src = builder.AddSystem(ConstantVectorSource(xd))
    builder.Connect(src.get_output_port(), plant.get_desired_state_input_port(h.instance))
    ff = builder.AddSystem(ConstantVectorSource(u0))
    builder.Connect(ff.get_output_port(), plant.get_actuation_input_port(h.instance))
    return BarePlantDiagram(builder, dict(plant=plant, scene_graph=scene_graph, handles=h))


# --------------------------------------------------------------------------
# Stations
# --------------------------------------------------------------------------
BENCH_MOVE = np.array([1.0, -1.0, 0.5]) * 0.02  # stage moves of the moving benchmarks [m] (5 s at 4 mm/s)


def _moving_command(station, context, move=BENCH_MOVE):
    """Fix a command that keeps the stages moving for seconds."""
    z0 = station.GetOutputPort("sim.carriage_position").Eval(context)
    station.GetInputPort("motors.position_command").FixValue(context, z0 + move)
    station.GetInputPort("motors.stop").FixValue(context, [0.0])


def _bare_moving(scenario, machine, move=BENCH_MOVE, duration=6.0):
    """The bare plant driven through the same stage moves by a C++ TrajectorySource."""
    from pydrake.systems.framework import DiagramBuilder as _Builder
    from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from analysis import stage_model as sm
    st = machine.stage
    b = _Builder()
    z0 = np.asarray(machine.reference_heights, dtype=float)
    plant, _, h, cfg, u0 = plant_builder.build_plant(b, scenario, machine, z0)
    ts = np.arange(0.0, duration, scenario.time_step)
    X = np.zeros((6, ts.size))
    for i in range(3):
        durs, accs = sm.plan_move(0.0, 0.0, float(move[i]), st.max_speed, st.max_acceleration)
        for k, t in enumerate(ts):
            p, v, _, _ = sm.eval_plan(t, 0.0, 0.0, durs, accs, float(move[i]))
            X[i, k] = (z0[i] + p) * h.line_norms[i]
            X[3 + i, k] = v * h.line_norms[i]
    src = b.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(ts, X)))
    b.Connect(src.get_output_port(), plant.get_desired_state_input_port(h.instance))
    ff = b.AddSystem(ConstantVectorSource(u0))
    b.Connect(ff.get_output_port(), plant.get_actuation_input_port(h.instance))
    return b.Build()


def station_benchmarks(duration: float = 1.0, repeats: int = 5, scenario: Scenario = None) -> dict:
    """Real-time factors at the scenario's plant step (1 ms), side by side in one run.

    Every diagram is simulated in ``repeats`` interleaved slices of ``duration``
    simulated seconds (after a warm-up); each factor is simulated time over this
    process's CPU time, the best slice of each (robust against other processes
    on a shared machine). The stages move throughout (20 mm moves at 4 mm/s)
    except in ``bare_plant_rtf``:

    * ``bare_plant_rtf``: the multibody plant alone, carriages held (PD at a
      constant desired state, constant gravity feed-forward), no Python systems;
    * ``bare_plant_moving_rtf``: the same plant driven through the benchmark's
      stage moves by a C++ trajectory source (the physics cost of moving);
    * ``multibody_station_rtf``, ``kinematic_station_rtf``: the full stations;
    * ``multibody_station_vs_bare`` (vs the held plant) and
      ``multibody_station_vs_bare_moving`` (like for like): the lead's target is >= 0.6.
    """
    scenario = default_scenario() if scenario is None else scenario
    machine = load_machine(scenario.machine)
    diagrams = {
        "bare_plant_rtf": (MakeBarePlantDiagram(scenario, machine), None),
        "bare_plant_moving_rtf": (_bare_moving(scenario, machine, duration=0.2 + repeats * duration + 0.5), None),
        "multibody_station_rtf": (MakeStation(scenario, plant="multibody"), _moving_command),
        "kinematic_station_rtf": (MakeStation(scenario, plant="kinematic"), _moving_command),
    }
    sims = {}
    for key, (diagram, prepare) in diagrams.items():
        sim = Simulator(diagram)
        if prepare is not None:
            prepare(diagram, sim.get_mutable_context())
        sim.Initialize()
        sim.AdvanceTo(0.1)  # warm-up: first events, caches
        sims[key] = sim
    best = {key: 0.0 for key in sims}
    for _ in range(repeats):
        for key, sim in sims.items():
            t0 = sim.get_context().get_time()
            c0 = time.process_time()
            sim.AdvanceTo(t0 + duration)
            best[key] = max(best[key], duration / max(time.process_time() - c0, 1e-9))
    out = {"time_step": scenario.time_step, "duration": duration, "repeats": repeats}
    out.update(best)
    out["multibody_station_vs_bare"] = best["multibody_station_rtf"] / best["bare_plant_rtf"]
    out["multibody_station_vs_bare_moving"] = best["multibody_station_rtf"] / best["bare_plant_moving_rtf"]
    return out


# --------------------------------------------------------------------------
# The measurement job
# --------------------------------------------------------------------------
def _zoh_of_log(times, data, period: float, h: float):
    """The held input a discrete consumer (step h) saw, from a log taken every ``period``.

    A periodic log entry at t_k is taken before the updates at t_k, so it holds the
    value in force on (t_k - period, t_k]: hold it from t_k - period + h / 2 on.
    """
    t = np.asarray(times, float)
    breaks = np.r_[t - period + 0.5 * h, t[-1] + 0.5 * h + period]
    return PiecewisePolynomial.ZeroOrderHold(breaks, np.hstack([data, data[:, -1:]]))


def job_benchmarks(n_points: int = 3, slice_s: float = 0.5, scenario: Scenario = None) -> dict:
    """Real-time factors of the closed-loop job against the bare plant, in one run.

    The measurement job (``n_points`` points of the default scenario on the
    multibody plant, 1 ms step; about 25 s simulated for 3 points) runs in slices
    of ``slice_s`` simulated seconds; after each slice the bare plant
    (``MakeBarePlantDiagram``: carriages held, no Python systems)
    advances as far, so both see the same machine load. Factors are simulated
    time over this process's CPU time.

    * ``job_rtf``, ``bare_plant_rtf``, ``job_vs_bare`` (target: >= 0.6);
    * ``job_plant_replay_rtf``: the same plant alone, fed the plant inputs the job
      produced (stage command line and gravity feed-forward, logged in the job and
      replayed by C++ sources; ``replay_exact`` says the plant state matched the
      job's bit for bit): the physics of the job's motion, with no devices,
      controller or Python. ``job_vs_replay`` is the share of the job's time that
      the plant's own physics takes; ``replay_vs_bare`` is the bound on
      ``job_vs_bare`` with zero overhead.
    * ``multibody_station_rtf``, ``bare_plant_moving_rtf`` from ``station_benchmarks``.
    """
    sc = scenario if scenario is not None else load_scenario(None, [f"job.n_points={int(n_points)}", "plant=multibody"])
    machine = load_machine(sc.machine)
    logs = {}

    def instrument(builder, parts):  # log the plant's inputs at their update periods
        logs["motors"] = parts["motors"]
        for key, system, port in (("interp", parts["motors"], "true_interp"),
                                  ("ff", parts["feed_forward"], "actuation")):
            logs[key] = (LogVectorOutput(system.GetOutputPort(port), builder, system.period), system.period)

    parts = build_job_diagram(sc, None, plant="multibody", instrument=instrument)
    sim = Simulator(parts.diagram)
    ctx = sim.get_mutable_context()
    cctx = parts.controller.GetMyContextFromRoot(ctx)
    bare = Simulator(MakeBarePlantDiagram(sc, machine))
    sim.Initialize()
    bare.Initialize()
    t_limit = sc.job.max_sim_time if sc.job.max_sim_time > 0 else estimate_duration(sc.job, len(parts.geometry.targets))
    cpu_job = cpu_bare = 0.0
    t = 0.0
    status = parts.controller.GetOutputPort("status").Eval(cctx)
    while t < t_limit and not (status.done or status.failed):
        t = min(t + slice_s, t_limit)
        c0 = time.process_time()
        sim.AdvanceTo(t)
        c1 = time.process_time()
        bare.AdvanceTo(t)
        c2 = time.process_time()
        cpu_job += c1 - c0
        cpu_bare += c2 - c1
        status = parts.controller.GetOutputPort("status").Eval(cctx)
    t_job = ctx.get_time()

    # The plant alone, replaying the job's plant inputs.
    h = sc.time_step
    sctx = parts.station.GetMyContextFromRoot(ctx)
    b = DiagramBuilder()
    plant, _, handles, _, _ = plant_builder.build_plant(b, sc, machine, logs["motors"].initial_true_heights())
    src = {}
    for key in ("interp", "ff"):
        logger, period = logs[key]
        log = logger.GetLog(logger.GetMyContextFromRoot(ctx))
        src[key] = b.AddSystem(TrajectorySource(_zoh_of_log(log.sample_times(), log.data(), period, h)))
    line = b.AddSystem(TimeLinearCarriages(handles.line_norms))
    b.Connect(src["interp"].get_output_port(), line.get_input_port())
    b.Connect(line.get_output_port(), plant.get_desired_state_input_port(handles.instance))
    b.Connect(src["ff"].get_output_port(), plant.get_actuation_input_port(handles.instance))
    replay_diagram = b.Build()
    replay = Simulator(replay_diagram)
    replay.Initialize()
    c0 = time.process_time()
    replay.AdvanceTo(t_job)
    cpu_replay = time.process_time() - c0
    x_job = parts.station.GetOutputPort("sim.plant_state").Eval(sctx)
    x_rep = plant.get_state_output_port().Eval(plant.GetMyContextFromRoot(replay.get_context()))

    st = station_benchmarks(duration=1.0, repeats=3, scenario=sc)
    out = {
        "time_step": h, "n_points": len(parts.geometry.targets), "job_done": bool(status.done),
        "sim_time": t_job,
        "job_rtf": t_job / cpu_job,
        "bare_plant_rtf": t_job / cpu_bare,
        "job_plant_replay_rtf": t_job / cpu_replay,
        "replay_exact": bool(np.array_equal(x_job, x_rep)),
        "multibody_station_rtf": st["multibody_station_rtf"],
        "bare_plant_moving_rtf": st["bare_plant_moving_rtf"],
    }
    out["job_vs_bare"] = out["job_rtf"] / out["bare_plant_rtf"]
    out["job_vs_replay"] = out["job_rtf"] / out["job_plant_replay_rtf"]
    out["replay_vs_bare"] = out["job_plant_replay_rtf"] / out["bare_plant_rtf"]
    return out


# --------------------------------------------------------------------------
# The hardware station
# --------------------------------------------------------------------------
def hardware_station_benchmarks(duration: float = 5.0, scenario=None) -> dict:
    """Achieved real-time rate and worst event lateness of the hardware station at 750 Hz.

    Emulators backed by the simulated machine run in this process (pseudo-terminals,
    the Zaber line paced at 9600 baud, lasers streaming at 750 Hz, the probe line over
    RFC 2217); the station's stages move through a 20 mm triangle move while the
    Simulator runs at real-time rate 1.0 for ``duration`` s. Lateness is wall time
    minus simulated time at each 750 Hz laser event, from its on-time baseline (see
    ``adapter_base.EventTiming``). ``baseline_*``: a bare 750 Hz Python event on the same
    machine, for comparison (on a shared machine most of the jitter is the machine's).
    """
    scenario = default_scenario() if scenario is None else scenario
    out = {"duration_s": duration, "tick_hz": 750.0}
    t0 = time.perf_counter()
    with start_emulators(scenario, backed_by_sim=True, homed=True) as emu:  # homed earlier: the benchmark times the job
        out["emulators_start_s"] = time.perf_counter() - t0
        station = MakeHardwareStation(scenario, urls=emu.urls, truth=emu.truth)
        hw = station.hardware
        try:
            t0 = time.perf_counter()
            hw.open(5.0)
            out["open_s"] = time.perf_counter() - t0
            sim = Simulator(station)
            sim.set_target_realtime_rate(1.0)
            ctx = sim.get_mutable_context()
            z = hw.motors.positions()
            station.GetInputPort("motors.position_command").FixValue(ctx, z + np.array([0.02, -0.02, 0.01]))
            station.GetInputPort("motors.stop").FixValue(ctx, [0.0])
            sim.Initialize()
            w0, c0 = time.perf_counter(), time.process_time()
            sim.AdvanceTo(duration)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            tim = hw.lasers.timing.summary()
            out.update({
                "achieved_realtime_rate": duration / wall,
                "worst_lateness_ms": tim["worst_lateness_s"] * 1e3,
                "mean_lateness_ms": tim["mean_lateness_s"] * 1e3,
                "p99_lateness_ms": tim["p99_lateness_s"] * 1e3,
                "events_750hz": tim["events"],
                "events_late_over_1ms": tim["events_late_over_1ms"],
                "process_cpu_fraction": cpu / wall,
                "stage_moves_sent": hw.motors.commands_sent,
                "faults": [str(f) for f in hw.faults(ctx)],
                "lateness_histogram_ms": tim["lateness_histogram_ms"],
            })
        finally:
            hw.close()
    out.update(_baseline_lateness(duration))
    return out


class _Tick(LeafSystem):
    """A bare 750 Hz Python event: the machine's own real-time jitter, for comparison."""

    def __init__(self):
        from hw_interface.adapter_base import TICK, EventTiming

        super().__init__()
        self.timing = EventTiming()
        self.DeclareDiscreteState(1)
        self.DeclarePeriodicUnrestrictedUpdateEvent(TICK, 0.0, lambda c, s: self.timing.record(c.get_time()))


def _baseline_lateness(duration: float) -> dict:
    b = DiagramBuilder()
    tick = b.AddSystem(_Tick())
    sim = Simulator(b.Build())
    sim.set_target_realtime_rate(1.0)
    sim.Initialize()
    sim.AdvanceTo(duration)
    tim = tick.timing.summary()
    return {"baseline_worst_lateness_ms": tim["worst_lateness_s"] * 1e3,
            "baseline_p99_lateness_ms": tim["p99_lateness_s"] * 1e3,
            "baseline_note": "the same 750 Hz Python event alone (no devices, no threads): this machine's jitter"}


# --------------------------------------------------------------------------
# Programs
# --------------------------------------------------------------------------
def program_benchmarks(n_points: int = 5) -> dict:
    """The sphere program against the sphere job, in one process (multibody plant, default errors).

    Both measure the first ``n_points`` of the ISO 10360-5 pattern on the reference
    sphere through the executor; the program adds its validation, pre-flight, fits,
    evaluations and reports. Figures: each one's CPU time and simulated time, and
    ``program_vs_job`` (CPU time ratio; target <= 1.1).
    """
    import tempfile

    from diagrams.job import run_job
    from diagrams.program import load_program
    from diagrams.program_run import run_program

    sc = load_scenario(None, [f"job.n_points={int(n_points)}", "plant=multibody"])
    out = {"n_points": int(n_points)}
    with tempfile.TemporaryDirectory() as tmp:
        c0 = time.process_time()
        job = run_job(sc, out_dir=f"{tmp}/job")
        out["job_cpu_s"] = time.process_time() - c0
        out["job_sim_time_s"] = job.sim_time
        prog = load_program("sphere")
        prog.features[0].n_points = int(n_points)
        prog.evaluations = [e for e in prog.evaluations if e.kind != "sphericity" or n_points >= 5]
        c0 = time.process_time()
        res = run_program(prog, sc, f"{tmp}/program")
        out["program_cpu_s"] = time.process_time() - c0
        out["program_sim_time_s"] = res.sim_time
    out["program_vs_job"] = out["program_cpu_s"] / out["job_cpu_s"]
    out["both_done"] = bool(job.ok and res.ok)
    out.update(transit_benchmarks())
    return out


def transit_benchmarks(program: str = "prismatic_part") -> dict:
    """The executor's safe-transit planning (``analysis.transit.plan_transit``) for every touch of
    ``program`` from the previous touch's retract point: CPU time per touch. A candidate path
    (an arc round a block) that cuts the part used to be subdivided move by move to full depth
    before it was given up; it now ends at its first move that stays unsafe (the same paths)."""
    from analysis import kinematics as K
    from analysis.transit import plan_transit
    from diagrams.program import load_program, placed_workpieces, plan_features

    m = load_machine("thesis_prototype")
    job = load_scenario(None, []).job.validate()
    prog = load_program(program)
    scene = placed_workpieces(prog.part)
    plans = plan_features(prog, float(m.probe.stylus_ball_radius))
    c = np.vstack([fp.contacts for fp in plans])
    d = -np.vstack([fp.normals for fp in plans])
    z = np.asarray(m.reference_heights, float)
    here = K.forward(m, z[None]).tip[0]
    c0 = time.process_time()
    for k in range(len(c)):
        start = c[k] - job.approach_distance * d[k]
        plan_transit(m, job, scene, z, here, start - job.preposition_distance * d[k], start, c[k])
        here = c[k] - job.retract_distance * d[k]
        z = K.inverse(m, here[None]).z[0]
    cpu = time.process_time() - c0
    return {"transit_program": program, "transit_touches": len(c), "transit_cpu_per_touch_ms": cpu / len(c) * 1e3,
            "transit_note": "before the first-failure exit (same paths): 2.07 s wall per touch at load 3.7 (53.7 s for 26 touches; new 2.5 s in the same run)"}
