"""Error budgets of the micro-CMM as data (seed 002 Ch. 4.5.1, Tables 5-7).

A budget is a list of error *terms*. Each term names its source, says which
model quantity it affects, gives its size in SI units and states its
distribution explicitly:

* ``rectangular``: ``value`` is the half-width e; standard uncertainty e/sqrt(3)
  (GUM 4.3.7: a bound +-e with no other knowledge is a rectangular distribution).
* ``normal``: ``value`` is an expanded uncertainty U = k sigma with the stated
  ``coverage_factor`` k; standard uncertainty U/k.

The thesis mixes the two (eq. 35 takes sigma = e/3 for a bound +-e, while its
Monte-Carlo, Appendix B-5, draws uniformly in +-e, whose sigma is e/sqrt(3) =
1.73 times larger). The budgets here follow the GUM: a bare bound is
rectangular. ``as_eq35(budget)`` gives the thesis's eq.-35 reading (every
rectangular +-e becomes normal with k = 3) for comparisons with its tables.

What a term affects (the model's input quantities, per leg i = a, b, c):

==============  ==============================================================
``pivot_x/y/z`` coordinates of pivot P_i as the estimator assumes them: joint
                run-out, runner-block parallelism, identification of the lines
``stage_z``     the stage's reading of the pivot height z_i (motor accuracy,
                backlash). Used where an estimator reads the stages.
``leg``         leg length l_i = r_i + d_i directly: laser reading r_i, dead
                distance d_i [m]
``abbe``        Abbe angle alpha_i [rad] with the lever ``offset`` [m]
                (Ch. 6.2.5): leg error offset * tan(alpha_i)
``cosine``      cosine angle theta_i [rad] (Ch. 6.2.6): leg error
                r_i (cos theta_i - 1) <= 0, second order and one-sided
``beta``        beam angles beta_ab, beta_bc, beta_ca [rad] (deformation of the
                tetrahedron); "leg" i of a beta term is the pair (ab, bc, ca)
``tip_x/y/z``   the probe (trigger repeatability, pre-travel), added to the tip
==============  ==============================================================

Every budget must cover every one of these (a negligible source is given with
value 0 and a comment saying why), so a forgotten source is an error, not a
silent zero. Values are SI; angles in radians. ``load_budget(name_or_path)``
validates and names the offending term on any problem.
"""


import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from analysis.machine import named_yaml

BUDGET_DIR = Path(__file__).parent / "budgets"

DISTRIBUTIONS = ("rectangular", "normal")
LENGTH_AFFECTS = ("pivot_x", "pivot_y", "pivot_z", "stage_z", "leg", "tip_x", "tip_y", "tip_z")
ANGLE_AFFECTS = ("abbe", "cosine", "beta")
AFFECTS = LENGTH_AFFECTS + ANGLE_AFFECTS
REQUIRED_AFFECTS = AFFECTS  # every budget must say something about each


@dataclass
class Term:
    """One error source of a budget (SI units, angles in rad)."""

    source: str = ""  # short name, e.g. "x_i", "es_i", "alpha_i"
    description: str = ""  # what it is
    affects: list[str] = field(default_factory=list)  # subset of AFFECTS
    value: float = math.nan  # half-width (rectangular) or U = k sigma (normal)
    values: list[float] = field(default_factory=list)  # optional per leg a, b, c (overrides value)
    distribution: str = ""  # "rectangular" | "normal"
    coverage_factor: float = math.nan  # k, normal only
    offset: float = math.nan  # Abbe lever arm [m], abbe only
    comment: str = ""  # provenance

    # ----------------------------------------------------------------------
    def per_leg(self) -> np.ndarray:
        """The term's value for legs (or beam pairs) a, b, c, shape (3,)."""
        if self.values:
            return np.asarray(self.values, dtype=float)
        return np.full(3, float(self.value))

    def standard_uncertainty(self) -> np.ndarray:
        """Standard uncertainty of the term's quantity per leg (GUM), shape (3,).

        Rectangular half-width e: e / sqrt(3). Normal U with factor k: U / k.
        For abbe/cosine/beta this is the angle's standard uncertainty [rad].
        """
        v = self.per_leg()
        if self.distribution == "rectangular":
            return v / math.sqrt(3.0)
        return v / self.coverage_factor

    def is_zero(self) -> bool:
        return bool(np.all(self.per_leg() == 0.0))


@dataclass
class Budget:
    name: str = ""
    description: str = ""
    terms: list[Term] = field(default_factory=list)

    def validate(self, origin: str = ""):
        where = f"budget {self.name or origin!r}"
        if not self.terms:
            raise ValueError(f"{where}: has no terms")
        seen = set()
        covered = set()
        for idx, t in enumerate(self.terms):
            label = t.source or f"terms[{idx}]"
            tw = f"{where} term {label!r}"
            if not t.source:
                raise ValueError(f"{where} terms[{idx}]: 'source' (the term's name) is missing")
            if t.source in seen:
                raise ValueError(f"{tw}: source name used twice")
            seen.add(t.source)
            if not t.affects:
                raise ValueError(f"{tw}: 'affects' is missing (one or more of {', '.join(AFFECTS)})")
            for a in t.affects:
                if a not in AFFECTS:
                    raise ValueError(f"{tw}: affects {a!r} is unknown; known: {', '.join(AFFECTS)}")
            kinds = {a in ANGLE_AFFECTS for a in t.affects}
            if len(kinds) > 1 or (len(t.affects) > 1 and set(t.affects) & set(ANGLE_AFFECTS)):
                raise ValueError(f"{tw}: an angle term ({', '.join(ANGLE_AFFECTS)}) must affect only itself")
            if t.values and set(t.affects) & {"tip_x", "tip_y", "tip_z"}:
                raise ValueError(f"{tw}: a probe (tip_*) term takes one 'value', not per-leg 'values'")
            if t.values:
                if len(t.values) != 3:
                    raise ValueError(f"{tw}: 'values' needs 3 entries (legs a, b, c), got {len(t.values)}")
            elif t.value is None or math.isnan(t.value):
                raise ValueError(f"{tw}: 'value' is missing")
            v = t.per_leg()
            if not np.all(np.isfinite(v)):
                raise ValueError(f"{tw}: value {v.tolist()} is not finite")
            if np.any(v < 0):
                raise ValueError(f"{tw}: value {v.tolist()} is negative (give the half-width or U >= 0)")
            angle = t.affects[0] in ANGLE_AFFECTS
            if angle and np.any(v > 0.1):
                raise ValueError(f"{tw}: angle {v.tolist()} rad is implausible (degrees given? use radians)")
            if not angle and np.any(v > 0.01):
                raise ValueError(f"{tw}: length {v.tolist()} m is implausible (millimetres given? use metres)")
            if t.distribution not in DISTRIBUTIONS:
                raise ValueError(f"{tw}: distribution {t.distribution!r} is unknown; known: "
                                 f"{', '.join(DISTRIBUTIONS)}")
            if t.distribution == "normal":
                k = t.coverage_factor
                if k is None or math.isnan(k) or not (0 < k <= 10):
                    raise ValueError(f"{tw}: a normal term needs coverage_factor k in (0, 10], got {k!r}")
            elif not math.isnan(t.coverage_factor):
                raise ValueError(f"{tw}: coverage_factor is only meaningful for distribution 'normal'")
            if "abbe" in t.affects:
                if math.isnan(t.offset) or t.offset < 0 or t.offset > 0.1:
                    raise ValueError(f"{tw}: an abbe term needs offset (the lever arm) in [0, 0.1] m, "
                                     f"got {t.offset!r}")
            elif not math.isnan(t.offset):
                raise ValueError(f"{tw}: offset is only meaningful for an 'abbe' term")
            covered.update(t.affects)
        missing = [a for a in REQUIRED_AFFECTS if a not in covered]
        if missing:
            raise ValueError(f"{where}: no term for {', '.join(repr(m) for m in missing)} "
                             "(every source must be stated; give value 0 with a comment if negligible)")
        return self

    def term(self, source: str) -> Term:
        for t in self.terms:
            if t.source == source:
                return t
        raise KeyError(source)


def budget_names() -> list[str]:
    return sorted(p.stem for p in BUDGET_DIR.glob("*.yaml"))


def budget_path(name_or_path) -> Path:
    return named_yaml(name_or_path, BUDGET_DIR, "budget", "budget")


def load_budget(name_or_path: str | os.PathLike = "table6") -> Budget:
    """Load and validate a budget by name (analysis/budgets/*.yaml) or from a YAML file."""
    if isinstance(name_or_path, Budget):
        return name_or_path.validate()
    from pydrake.common.yaml import yaml_load_typed

    path = budget_path(name_or_path)
    try:
        b = yaml_load_typed(schema=Budget, filename=str(path))
    except (RuntimeError, ValueError) as exc:
        raise ValueError(f"budget file {str(path)!r}: {exc}") from None
    if not b.name:
        b.name = path.stem
    return b.validate(origin=str(path))


def load_budget_text(text: str) -> Budget:
    """Load and validate a budget from a YAML string (tests, programmatic use)."""
    from pydrake.common.yaml import yaml_load_typed

    try:
        b = yaml_load_typed(schema=Budget, data=text)
    except (RuntimeError, ValueError) as exc:
        raise ValueError(f"budget: {exc}") from None
    return b.validate()


def as_eq35(budget: Budget) -> Budget:
    """The thesis's eq.-35 reading: every rectangular +-e becomes normal, k = 3.

    Only for comparisons with the thesis's analytical numbers; the GUM reading
    (rectangular, sigma = e/sqrt(3)) is the default everywhere else.
    """
    terms = [replace(t, distribution="normal", coverage_factor=3.0) if t.distribution == "rectangular" else t
             for t in budget.terms]
    return Budget(name=f"{budget.name}_eq35", description=budget.description + " (eq. 35: sigma = e/3)",
                  terms=terms).validate()


def scaled(budget: Budget, factor: float, affects: str | None = None) -> Budget:
    """A copy with every term (or only those affecting ``affects``) scaled by ``factor``."""
    terms = []
    for t in budget.terms:
        if affects is None or affects in t.affects:
            t = replace(t, value=t.value * factor, values=[v * factor for v in t.values])
        terms.append(t)
    return Budget(name=f"{budget.name}_x{factor:g}", description=budget.description, terms=terms).validate()
