"""Scenario: everything a simulated (or hardware) run needs, as a YAML dataclass.

Loaded with ``pydrake.common.yaml.yaml_load_typed``; command-line overrides are
layered on top (``load_scenario(path, overrides=[...])``). SI units.
"""
from dataclasses import dataclass, field

from diagrams.job_config import JobSpec


@dataclass
class ComponentModels:
    """Which error sources the simulated devices include.

    ``ideal: true`` zeroes every error source (quantisation, noise, backlash,
    linearity, pre-travel, misalignment) — the regression switch.
    """

    ideal: bool = False
    laser_noise: bool = True  # resolution at 750 Hz as white noise
    laser_linearity: bool = True  # fixed linearity error profile per sensor
    laser_quantisation: bool = True  # 14-bit digital output
    laser_misalignment: bool = True  # Abbe offset and cosine angle (Ch. 6.2.5-6.2.6)
    stage_backlash: bool = True
    stage_positioning_error: bool = True  # travel-dependent error (Ch. 6.2.8, Fig. 50)
    stage_quantisation: bool = True  # microsteps
    probe_pretravel: bool = True  # direction-dependent pre-travel and repeatability


@dataclass
class Workpiece:
    """A workpiece on the table; pose in the machine frame [m]."""

    name: str = "reference_sphere"
    kind: str = "sphere"  # sphere | ring | block
    position: list[float] = field(default_factory=lambda: [0.0, 0.0, -0.33])
    radius: float = 0.0125  # sphere radius / ring inner radius [m]
    size: list[float] = field(default_factory=lambda: [0.02, 0.02, 0.01])  # block / ring outer [m]


@dataclass
class Scenario:
    machine: str = "thesis_prototype"  # preset name or YAML file
    components: ComponentModels = field(default_factory=ComponentModels)
    workpieces: list[Workpiece] = field(default_factory=lambda: [Workpiece()])
    job: JobSpec = field(default_factory=JobSpec)
    random_seed: int = 1  # seeds every random generator of the devices
    time_step: float = 1e-3  # plant step [s]
    meshcat: bool = False
    hardware: dict[str, str] = field(default_factory=dict)  # device -> pyserial URL (hardware mode)
