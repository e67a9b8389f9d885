"""Configuration of a measurement job (owned by the job/controller code).

SI units. The default job measures a reference sphere with 25 points in the
ISO 10360-5 pattern on the default workpiece.
"""
from dataclasses import dataclass


@dataclass
class JobSpec:
    kind: str = "sphere"  # "sphere" (more kinds may be added)
    workpiece: str = "reference_sphere"  # name of a workpiece in the scenario
    n_points: int = 25  # ISO 10360-5: 25 points
    approach_distance: float = 2e-3  # start of the slow approach, off the surface [m]
    approach_speed: float = 0.5e-3  # slow approach [m/s]
    retract_distance: float = 2e-3  # retract after a touch [m]
    segment_length: float = 0.5e-3  # slow approach split into segments [m] (Ch. 5.3.2)
    position_tolerance: float = 1e-6  # sequential movement: |z* - z| to stop iterating [m]
    max_iterations: int = 10  # sequential movement iterations per stage
    move_timeout: float = 120.0  # any single wait [s]
    controller: str = "sequential"  # "sequential" (Ch. 5.3.1) or "coordinated"
