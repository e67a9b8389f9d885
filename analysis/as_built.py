"""The machine as built: its geometry deviates from the preset the controller believes.

A real micro-CMM's pivot lines, beam angles, dead distances and stage zeros are
not where the preset says (the thesis's prototype was hundreds of um off against
a master CMM, Ch. 6). The simulated twin therefore runs its plant, lasers and
probe on an *as-built* machine, while the IK planner, the estimator and the
controller keep the preset they were given (nominal, or a calibrated one).

The deviations are the 21 parameters of ``analysis/identification.py``
(``PARAM_NAMES``: per pivot line g, h, m, n; the beam angles; the dead distances;
the stage zero offsets o), drawn from an error budget or given explicitly.
What a budget term means for the geometry (the other terms are device errors,
which the laser, stage and probe models of the twin produce themselves):

============================  =================================================
budget term (``affects``)      as-built parameter
============================  =================================================
``pivot_x``                    g_i (pivot x at z = 0)
``pivot_y``                    m_i (pivot y at z = 0)
``stage_z`` and ``pivot_z``    o_i (stage zero offset: pivot height at reading 0)
``leg``, source ``d_i``        d_i (dead distance l_i - r_i)
``beta``                       beta_ab, beta_bc, beta_ca
============================  =================================================

A rectangular term of half-width e is drawn uniformly in [-e, e]; a normal term
of expanded uncertainty U with factor k as N(0, U/k). Slopes h, n are not in the
budgets (0 unless given). Table 6's z_i lumps every stage-height error of the
prototype (the thesis's reading); drawn here as a zero offset it is the dominant
static part; the stages' own scale and positioning errors stay in the motor
model (``devices.motors.scale_error``).

No ``from __future__ import annotations`` here: ``AsBuiltSpec`` is a scenario section
read by ``yaml_load_typed``, which needs real type objects.
"""
import math
from dataclasses import dataclass, field

import numpy as np

from analysis.budgets import Budget, load_budget
from analysis.identification import PARAM_NAMES, pack, unpack
from analysis.machine import Machine

# Parameter kinds: the index of each name's group in PARAM_NAMES.
_GROUP = {"pivot_x": "g", "pivot_y": "m", "stage_z": "o", "pivot_z": "o", "beta": "beta", "d_i": "d"}
# Plausible bound of one deviation, by unit: beyond it a unit is wrong (mm for m, deg for rad).
_BOUND = {"m": 5e-3, "rad": 0.05, "-": 0.05}


def unit_of(name: str) -> str:
    """The SI unit of parameter ``name``: 'm', 'rad' (beta) or '-' (slopes h, n)."""
    if name.startswith("beta"):
        return "rad"
    if name.startswith(("h_", "n_")):
        return "-"
    return "m"


@dataclass
class AsBuiltSpec:
    """How the twin's geometry deviates from its preset (the ``as_built`` scenario section).

    ``preset``: the machine the deviations apply to ("" = the scenario's ``machine``;
    set it when the controller runs a calibrated preset of the same twin);
    ``budget``: a budget name or YAML file to draw deviations from ("" = none);
    ``seed``: seed of the draw (-1 = the scenario's random_seed); ``deviations``:
    parameter name -> deviation added on top of the draw [m, rad, -] (names:
    ``analysis.identification.PARAM_NAMES``).
    """

    preset: str = ""
    budget: str = ""
    seed: int = -1
    deviations: dict[str, float] = field(default_factory=dict)

    @property
    def active(self) -> bool:
        return bool(self.budget) or bool(self.preset) or any(v != 0 for v in self.deviations.values())


def _param_index(prefix: str) -> list[int]:
    return [i for i, n in enumerate(PARAM_NAMES) if n.split("_")[0] == prefix]


def budget_halfwidths(budget: Budget) -> tuple[np.ndarray, np.ndarray]:
    """Per parameter: (scale, is_normal). Rectangular: half-width; normal: sigma (U/k)."""
    scale = np.zeros(len(PARAM_NAMES))
    normal = np.zeros(len(PARAM_NAMES), bool)
    for t in budget.terms:
        keys = [a for a in t.affects if a in _GROUP]
        if "leg" in t.affects and t.source == "d_i":
            keys.append("d_i")
        for key in keys:
            idx = _param_index(_GROUP[key])
            v = t.per_leg() if t.distribution == "rectangular" else t.per_leg() / t.coverage_factor
            if t.distribution == "rectangular":
                # two rectangular terms on one parameter (stage_z, pivot_z): widths add (the bound)
                scale[idx] += v
            else:
                scale[idx] = np.sqrt(scale[idx] ** 2 + v**2)
                normal[idx] = True
    return scale, normal


def draw_deviations(budget: Budget | str, seed: int, n: int | None = None) -> np.ndarray:
    """Deviations of the 21 parameters drawn from ``budget``: shape (21,), or (n, 21) for n machines."""
    b = load_budget(budget) if isinstance(budget, str) else budget
    scale, normal = budget_halfwidths(b)
    rng = np.random.default_rng(seed)
    shape = (len(PARAM_NAMES),) if n is None else (int(n), len(PARAM_NAMES))
    u = rng.uniform(-1.0, 1.0, shape)
    g = rng.standard_normal(shape)
    return np.where(normal, g, u) * scale


def check_deviations(deviations: dict, where: str = "as_built.deviations") -> np.ndarray:
    """Named deviations -> (21,) vector; a ValueError names an unknown parameter or an implausible value."""
    d = np.zeros(len(PARAM_NAMES))
    for name, v in deviations.items():
        if name not in PARAM_NAMES:
            raise ValueError(f"scenario field '{where}.{name}': unknown parameter (known: {', '.join(PARAM_NAMES)})")
        unit = unit_of(name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and abs(v) <= _BOUND[unit]):
            hint = " (millimetres given?)" if unit == "m" else " (degrees given?)" if unit == "rad" else ""
            raise ValueError(f"scenario field '{where}.{name}' = {v!r}: must be a finite deviation of at most "
                             f"{_BOUND[unit]:g} {unit}{hint}")
        d[PARAM_NAMES.index(name)] = float(v)
    return d


def apply(nominal: Machine, deviation) -> Machine:
    """A copy of ``nominal`` with the 21 parameters moved by ``deviation``, validated."""
    m = unpack(nominal, pack(nominal) + np.asarray(deviation, float))
    try:
        return m.validate()
    except ValueError as exc:
        raise ValueError(f"as-built machine is impossible: {exc}") from None


def true_machine(nominal: Machine, spec: AsBuiltSpec, default_seed: int) -> Machine:
    """The machine the twin's plant, lasers and probe use: ``nominal`` moved by ``spec``."""
    if not spec.active:
        return nominal
    dev = check_deviations(spec.deviations)
    if spec.budget:
        dev = dev + draw_deviations(spec.budget, default_seed if spec.seed < 0 else spec.seed)
    m = apply(nominal, dev)
    label = f"budget {spec.budget}, seed {default_seed if spec.seed < 0 else spec.seed}" if spec.budget else "given"
    m.name = f"{nominal.name} as built ({label})"
    return m


def deviation_table(nominal: Machine, true: Machine) -> dict:
    """Parameter -> deviation of ``true`` from ``nominal`` in um (lengths), urad (angles) or 1e-6 (slopes)."""
    d = pack(true) - pack(nominal)
    unit = {"m": "um", "rad": "urad", "-": "ppm"}
    return {n: {"value": float(v * 1e6), "unit": unit[unit_of(n)]} for n, v in zip(PARAM_NAMES, d)}
