"""The station: the micro-CMM behind the ports the controller uses (systems/station_ports.py).

``MakeStation(scenario, hardware=False, plant=None)`` returns a ``StationDiagram``
(a Diagram with its ``machine``, ``scenario``, ``plant_kind`` and ``parts``).
``plant`` chooses the machine model behind the same ports:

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

``hardware=True`` builds the hardware station (pyserial adapters,
diagrams/hardware_station.py) from the scenario's ``hardware`` URLs; its ``sim.``
truth ports carry NaN unless sim-backed emulators give it their truth.

Ports: ``systems.station_ports.STATION_PORTS`` (the table is diagrams/PORTS.md).
Laser readings are l_i - d_i (the dead distance d_i is the machine's parameter).
Both inputs may be left unconnected: no command holds the stages, no stop = 0.
``motors.position_command`` semantics: a change of any element (exact float
comparison) starts a move of that stage; a target outside the stage travel is
rejected (the stage does not move). The initial command seen is the initial
pivot heights.
"""
import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import MatrixGain, ZeroOrderHold

from analysis import kinematics
from diagrams.hardware_station import MakeHardwareStation
from diagrams.scenario import Scenario, default_scenario, initial_heights, twin_machine
from systems import plant as plant_builder
from systems.kinematic_machine import KinematicMachine
from systems.lasers import LegsHistory, OptoNcdtLasers
from systems.motors import TimeLinearCarriages, ZaberStages
from systems.probe import TouchTriggerProbe
from systems.station_ports import StationDiagram, export_station_ports

PLANTS = ("multibody", "kinematic")
# Lasers of the multibody station: ticks of leg history folded in per Python update
# (``OptoNcdtLasers`` history mode; 0 = one Python update per plant step).
LASER_HISTORY = 10


def add_multibody_machine(builder, scenario, machine, z0, laser_history: int = None) -> dict:
    """Plant + devices of the multibody station; returns the parts (ports to export).

    ``laser_history``: the lasers' history mode (default ``LASER_HISTORY``; 0 = one
    Python update per plant step; both give the same readings).
    """
    dev = scenario.devices
    laser_history = LASER_HISTORY if laser_history is None else int(laser_history)
    motors = builder.AddNamedSystem("motors", ZaberStages(
        machine, scenario.components, dev.motors, scenario.random_seed, z0,
        static_load=plant_builder.static_stage_loads(machine)))
    z_true0 = motors.initial_true_heights()
    plant, scene_graph, h, cfg, u0 = plant_builder.build_plant(builder, scenario, machine, z_true0)
    nx = plant.num_multibody_states()
    Hn = h.line_norms

    # motors' true carriage line (c + w t) -> the plant's desired state (q, v) of the carriages.
    to_q = builder.AddNamedSystem("carriage_to_joint", TimeLinearCarriages(Hn))
    builder.Connect(motors.GetOutputPort("true_interp"), to_q.get_input_port())
    builder.Connect(to_q.get_output_port(), plant.get_desired_state_input_port(h.instance))
    ff = builder.AddNamedSystem("gravity_feed_forward", plant_builder.GravityFeedForward(plant, h, u0))
    builder.Connect(plant.get_state_output_port(), ff.get_input_port(0))
    builder.Connect(ff.GetOutputPort("actuation"), plant.get_actuation_input_port(h.instance))
    # The stages' thrust: the plant's net actuation sampled (C++) at the motors' update, in
    # the same discrete pass as the plant's step, so it reuses that step's SAP solution
    # (an unsampled read between steps would solve SAP again); the motors see it one
    # update period old.
    load = builder.AddNamedSystem("stage_load", ZeroOrderHold(motors.period, 3))
    builder.Connect(plant.get_net_actuation_output_port(h.instance), load.get_input_port())
    builder.Connect(load.get_output_port(), motors.GetInputPort("load"))

    legs = builder.AddNamedSystem("legs", MatrixGain(plant_builder.state_selection(
        [(j.position_start(), 1.0) for j in h.slide_joints], nx)))
    builder.Connect(plant.get_state_output_port(), legs.get_input_port())
    carriage = builder.AddNamedSystem("carriage_position", MatrixGain(plant_builder.state_selection(
        [(j.position_start(), 1.0 / Hn[i]) for i, j in enumerate(h.carriage_joints)], nx)))
    builder.Connect(plant.get_state_output_port(), carriage.get_input_port())

    lasers = builder.AddNamedSystem("lasers", OptoNcdtLasers(
        machine, scenario.components, dev.lasers, scenario.random_seed, initial_legs=cfg["slides"],
        tick=scenario.time_step, history=laser_history))
    if laser_history:
        # The legs of the last ticks in C++; the lasers fold them in when read (same samples).
        history = builder.AddNamedSystem("legs_history", LegsHistory(laser_history, scenario.time_step))
        builder.Connect(legs.get_output_port(), history.get_input_port())
        builder.Connect(history.get_output_port(), lasers.get_input_port(0))
    else:
        builder.Connect(legs.get_output_port(), lasers.get_input_port(0))

    vtip = dev.probe.max_tip_speed or kinematics.max_tip_speed(machine, motors.speed)
    probe = builder.AddNamedSystem("probe", TouchTriggerProbe(
        machine, scenario.components, dev.probe, scenario.workpieces, scenario.random_seed,
        mode="query", max_tip_speed=vtip))
    probe.set_geometry(h.stylus_geometry, h.workpiece_geometry)
    builder.Connect(scene_graph.get_query_output_port(), probe.get_input_port(0))
    # Rings need the ball's pose: the probe reads it from the query object too.

    # sim.tip_position: the stylus ball's SceneGraph pose (registered at the tetrahedron's
    # origin), from the probe (no Python system of its own: each costs at every step).

    meshcat = None
    if scenario.meshcat:
        from pydrake.geometry import MeshcatVisualizer, StartMeshcat

        meshcat = StartMeshcat()
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    return dict(plant=plant, scene_graph=scene_graph, handles=h, motors=motors, lasers=lasers, probe=probe,
                feed_forward=ff, tip_port=probe.GetOutputPort("tip_position"), carriage_port=carriage.get_output_port(),
                initial_configuration=cfg, meshcat=meshcat)




def add_kinematic_machine(builder, scenario, machine, z0) -> dict:
    """Kinematic stand-in + devices of the kinematic station; returns the parts (ports to export)."""
    dev = scenario.devices
    motors = builder.AddNamedSystem("motors", ZaberStages(
        machine, scenario.components, dev.motors, scenario.random_seed, z0,
        static_load=plant_builder.static_stage_loads(machine)))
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
    vtip = dev.probe.max_tip_speed or kinematics.max_tip_speed(machine, motors.speed)
    probe = builder.AddNamedSystem("probe", TouchTriggerProbe(
        machine, scenario.components, dev.probe, scenario.workpieces, scenario.random_seed,
        mode="analytic", max_tip_speed=vtip))
    builder.Connect(km.GetOutputPort("tip_pose"), probe.get_input_port(0))
    if scenario.meshcat:
        import warnings

        warnings.warn("scenario.meshcat: the kinematic station has no geometry to show; "
                      "use plant='multibody' for Meshcat", stacklevel=3)
    return dict(machine_model=km, motors=motors, lasers=lasers, probe=probe,
                tip_port=km.GetOutputPort("tip_position"), carriage_port=km.GetOutputPort("carriage_position"))


def MakeStation(scenario: Scenario = None, hardware: bool = False, plant: str = None, instrument=None,
                truth=None) -> StationDiagram:
    """Build the station Diagram for ``scenario`` (see the module docstring).

    ``instrument(builder, parts)``, if given, is called before the station is built
    (simulated stations only), with the parts dict: benchmarks and tests add
    loggers inside the station with it. ``truth``: the hardware station's source
    of the ``sim.`` ports (sim-backed emulators' ``SimulatedMachine``).
    """
    if scenario is None:
        scenario = default_scenario()
    if hardware or plant == "hardware":
        return MakeHardwareStation(scenario, truth=truth)
    plant = scenario.plant if plant is None else plant
    if plant not in PLANTS:
        raise ValueError(f"plant {plant!r}: use one of {', '.join(PLANTS)}")
    machine = twin_machine(scenario)  # as built: the controller keeps scenario.machine (diagrams/job.py)
    if scenario.time_step <= 0:
        raise ValueError(f"time_step = {scenario.time_step!r} must be > 0 s")
    builder = DiagramBuilder()
    z0 = initial_heights(scenario, machine)
    if plant == "kinematic":
        parts = add_kinematic_machine(builder, scenario, machine, z0)
    else:
        parts = add_multibody_machine(builder, scenario, machine, z0)
    export_station_ports(builder, parts["motors"], parts["lasers"], parts["probe"], parts["tip_port"],
                         parts["carriage_port"])
    if plant == "multibody":
        builder.ExportOutput(parts["plant"].get_state_output_port(), "sim.plant_state")
        builder.ExportOutput(parts["scene_graph"].get_query_output_port(), "sim.query_object")
    if instrument is not None:
        instrument(builder, parts)
    return StationDiagram(builder, f"station_{plant}", machine, scenario, plant, parts)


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
