"""The station: the simulated micro-CMM behind the ports the controller uses.

``MakeStation(scenario, hardware=False, plant=None)`` returns a Diagram (with
``station.machine`` / ``station.scenario`` / ``station.parts`` attached for
tests and tools). ``plant`` chooses the machine model behind the same ports:

* ``"multibody"`` (the default of ``Scenario.plant``): a discrete
  MultibodyPlant of the closed chain (SAP, ball constraints), position-commanded
  carriages (SAP implicit PD on the desired state plus gravity feed-forward),
  workpieces in SceneGraph, the probe asking SceneGraph for signed distances;
* ``"kinematic"``: an ideal, fast stand-in: carriages exactly at the motors'
  true positions, pose from the analytical forward kinematics, analytic
  probe distances (the ros2_control "ideal mock beside the physics").

Device timing (see each module): the stages update every 5 ms (the command
latency; the carriages follow the chord between updates at the plant step),
the lasers sample at 750 Hz and publish at the next 1 ms tick, the probe's
switch is evaluated whenever it is read (its seat state every 5 ms);
``motors.speed`` sets each stage's speed limit for its next moves.

``hardware=True`` builds the hardware station (pyserial adapters, diagrams/hardware_station.py)
from the scenario's ``hardware`` URLs; its ``sim.`` truth ports carry NaN unless sim-backed
emulators run in the same process.

Ports (SI units; every non-``sim.`` port exists with the same name, size and
kind in the simulated and the hardware station; copied from diagrams/PORTS.md):

| port | dir | size | unit | meaning |
|---|---|---|---|---|
| motors.position_command | in | 3 | m | absolute target pivot heights z_a, z_b, z_c; a change starts a move (Zaber Move Absolute) |
| motors.stop | in | 1 | - | > 0.5: stop all stages now (decelerate) and hold; commands ignored until it returns to 0 |
| motors.speed | in | 3 | m/s | speed limit per stage for moves started after it changes (Zaber Set Target Speed, cmd 42); 0 = the configured speed; optional |
| motors.position_reported | out | 3 | m | pivot height each stage believes (its microstep count x microstep, in the machine frame) |
| motors.status | out | 3 | - | Zaber status code per stage: 0 idle, 20 moving, 13 stalled |
| lasers.distance | out | 3 | m | latest laser reading r_i (held at the last valid value while invalid) |
| lasers.status | out | 3 | - | 0 valid, else the optoNCDT error code (16370 no object, 16372 too close, 16374 too far, ...) |
| probe.triggered | out | 1 | - | 1 while the touch-trigger probe is triggered |
| probe.overtravel | out | 1 | - | 1 when the stylus exceeds its overtravel: an emergency stop |
| sim.tip_position | out | 3 | m | simulation only: true probe tip (ball centre) |
| sim.carriage_position | out | 3 | m | simulation only: true pivot heights |
| sim.plant_state | out | n | - | simulation only (multibody variant) |
| sim.query_object | out | abstract | - | simulation only (multibody variant) |

Laser readings are l_i - d_i (the dead distance d_i is the machine's parameter).
Both inputs may be left unconnected: no command holds the stages, no stop = 0.
``motors.position_command`` semantics: a change of any element (exact float
comparison) starts a move of that stage; a target outside the stage travel is
rejected (the stage does not move). The initial command seen is the initial
pivot heights.

``benchmarks()`` measures real-time factors (bare plant, kinematic station,
multibody station) side by side in one run.
"""
import time

import numpy as np
from pydrake.systems.framework import DiagramBuilder

from analysis import kinematics
from analysis.machine import load_machine
from diagrams.scenario import Scenario, default_scenario
from systems.kinematic_machine import KinematicMachine
from systems.lasers import OptoNcdtLasers
from systems.motors import TimeLinearCarriages, ZaberStages
from systems.probe import TouchTriggerProbe

PLANTS = ("multibody", "kinematic")
CONTROL_INPUTS = ("motors.position_command", "motors.stop")
CONTROL_OUTPUTS = ("motors.position_reported", "motors.status", "lasers.distance", "lasers.status",
                   "probe.triggered", "probe.overtravel")


def max_tip_speed(machine, speed: float, safety: float = 2.0) -> float:
    """Bound of the tip speed [m/s] when every stage moves at ``speed``.

    max over the envelope corners and centre of ||d tip / d z||_2 * sqrt(3) speed,
    times ``safety``.
    """
    c = np.asarray(machine.envelope_centre)
    h = 0.5 * machine.envelope_size
    pts = [c] + [c + h * np.array([sx, sy, sz]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    z = kinematics.inverse(machine, np.array(pts)).z
    eps = 1e-6
    worst = 0.0
    base = kinematics.forward(machine, z).tip
    for j in range(3):
        dz = z.copy()
        dz[:, j] += eps
        col = (kinematics.forward(machine, dz).tip - base) / eps
        if j == 0:
            J = col[:, :, None]
        else:
            J = np.concatenate([J, col[:, :, None]], axis=2)
    worst = max(np.linalg.norm(J[k], 2) for k in range(J.shape[0]))
    return float(safety * worst * np.sqrt(3.0) * speed)


def _initial_heights(scenario: Scenario, machine) -> np.ndarray:
    z0 = scenario.initial_heights if scenario.initial_heights else machine.reference_heights
    return np.asarray(z0, dtype=float)


def export_station_ports(builder, motors, lasers, probe, tip_port, carriage_port) -> None:
    """Export the PORTS.md ports from the three device systems (simulated or adapters).

    The one place the station's port names are written: both stations call it,
    so their non-``sim.`` ports cannot drift apart.
    """
    builder.ExportInput(motors.GetInputPort("position_command"), "motors.position_command")
    builder.ExportInput(motors.GetInputPort("stop"), "motors.stop")
    builder.ExportInput(motors.GetInputPort("speed"), "motors.speed")
    builder.ExportOutput(motors.GetOutputPort("position_reported"), "motors.position_reported")
    builder.ExportOutput(motors.GetOutputPort("status"), "motors.status")
    builder.ExportOutput(lasers.GetOutputPort("distance"), "lasers.distance")
    builder.ExportOutput(lasers.GetOutputPort("status"), "lasers.status")
    builder.ExportOutput(probe.GetOutputPort("triggered"), "probe.triggered")
    builder.ExportOutput(probe.GetOutputPort("overtravel"), "probe.overtravel")
    builder.ExportOutput(tip_port, "sim.tip_position")
    builder.ExportOutput(carriage_port, "sim.carriage_position")


def MakeStation(scenario: Scenario = None, hardware: bool = False, plant: str = None, instrument=None):
    """Build the station Diagram for ``scenario`` (see the module docstring).

    ``instrument(builder, parts)``, if given, is called before the station is built
    (simulated stations only), with the parts dict: benchmarks and tests add
    loggers inside the station with it.
    """
    if scenario is None:
        scenario = default_scenario()
    if hardware or plant == "hardware":  # pyserial adapters: diagrams/hardware_station.py
        from diagrams.hardware_station import MakeHardwareStation

        return MakeHardwareStation(scenario)
    plant = scenario.plant if plant is None else plant
    if plant not in PLANTS:
        raise ValueError(f"plant {plant!r}: use one of {', '.join(PLANTS)}")
    machine = load_machine(scenario.machine)
    if scenario.time_step <= 0:
        raise ValueError(f"time_step = {scenario.time_step!r} must be > 0 s")
    builder = DiagramBuilder()
    z0 = _initial_heights(scenario, machine)
    dev = scenario.devices
    parts = {}

    if plant == "kinematic":
        from systems.plant import static_stage_loads

        motors = builder.AddNamedSystem("motors", ZaberStages(
            machine, scenario.components, dev.motors, scenario.random_seed, z0,
            static_load=static_stage_loads(machine)))
        km = builder.AddNamedSystem("machine", KinematicMachine(machine))
        line = builder.AddNamedSystem("carriage_interpolation", TimeLinearCarriages())
        builder.Connect(motors.GetOutputPort("true_interp"), line.get_input_port())
        builder.Connect(line.get_output_port(), km.get_input_port(0))
        z_true0 = motors.initial_true_heights()
        legs0 = kinematics.forward(machine, z_true0[None]).legs[0]
        lasers = builder.AddNamedSystem("lasers", OptoNcdtLasers(
            machine, scenario.components, dev.lasers, scenario.random_seed, initial_legs=legs0,
            tick=scenario.time_step))
        builder.Connect(km.GetOutputPort("legs"), lasers.get_input_port(0))
        vtip = dev.probe.max_tip_speed or max_tip_speed(machine, motors.speed)
        probe = builder.AddNamedSystem("probe", TouchTriggerProbe(
            machine, scenario.components, dev.probe, scenario.workpieces, scenario.random_seed,
            mode="analytic", max_tip_speed=vtip))
        builder.Connect(km.GetOutputPort("tip_pose"), probe.get_input_port(0))
        tip_port = km.GetOutputPort("tip_position")
        carriage_port = km.GetOutputPort("carriage_position")
        parts.update(machine_model=km)
        if scenario.meshcat:
            import warnings

            warnings.warn("scenario.meshcat: the kinematic station has no geometry to show; "
                          "use plant='multibody' for Meshcat", stacklevel=2)
    else:
        from systems import plant as plant_builder

        parts.update(plant_builder.AddMultibodyStation(builder, scenario, machine, z0))
        motors, lasers, probe = parts["motors"], parts["lasers"], parts["probe"]
        tip_port = parts["tip_port"]
        carriage_port = parts["carriage_port"]

    export_station_ports(builder, motors, lasers, probe, tip_port, carriage_port)
    if plant == "multibody":
        builder.ExportOutput(parts["plant"].get_state_output_port(), "sim.plant_state")
        builder.ExportOutput(parts["scene_graph"].get_query_output_port(), "sim.query_object")
    if instrument is not None:
        instrument(builder, dict(parts, motors=motors, lasers=lasers, probe=probe))
    diagram = builder.Build()
    diagram.set_name(f"station_{plant}")
    parts.update(motors=motors, lasers=lasers, probe=probe)
    diagram.machine = machine
    diagram.scenario = scenario
    diagram.plant_kind = plant
    diagram.parts = parts
    return diagram


def port_table(station) -> list[tuple[str, str, int]]:
    """(name, 'in'/'out', size; -1 for abstract) for every exported port."""
    from pydrake.systems.framework import PortDataType

    rows = []
    for i in range(station.num_input_ports()):
        p = station.get_input_port(i)
        rows.append((p.get_name(), "in", p.size() if p.get_data_type() == PortDataType.kVectorValued else -1))
    for i in range(station.num_output_ports()):
        p = station.get_output_port(i)
        rows.append((p.get_name(), "out", p.size() if p.get_data_type() == PortDataType.kVectorValued else -1))
    return rows


# --------------------------------------------------------------------------
# Benchmarks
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
    from systems import plant as plant_builder

    st = machine.stage
    b = _Builder()
    z0 = np.asarray(machine.reference_heights, dtype=float)
    plant, _, h, cfg, u0 = plant_builder._build_plant(b, scenario, machine, z0)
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


def benchmarks(duration: float = 1.0, repeats: int = 5, scenario: Scenario = None) -> dict:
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
    from pydrake.systems.analysis import Simulator

    from systems import plant as plant_builder

    scenario = default_scenario() if scenario is None else scenario
    machine = load_machine(scenario.machine)
    diagrams = {
        "bare_plant_rtf": (plant_builder.MakeBarePlantDiagram(scenario, machine), None),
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


if __name__ == "__main__":
    import json

    print(json.dumps(benchmarks(), indent=2))
