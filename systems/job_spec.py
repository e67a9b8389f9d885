"""Configuration of a measurement job: what the controller is told to do and how (SI units).

SI units (m, m/s, s, Hz). The default job measures a reference sphere with 25
points in the ISO 10360-5 pattern (analysis/features.py) on the default
workpiece with the sequential movement algorithm of the thesis (Ch. 5.3.1).
Loaded as part of a Scenario with ``yaml_load_typed`` (no postponed
annotations in this module: Drake's YAML reader needs the real types).
"""
from dataclasses import dataclass, field, fields

CONTROLLERS = ("sequential", "coordinated")


@dataclass
class JobSpec:
    kind: str = "sphere"  # "sphere" (more kinds may be added)
    workpiece: str = "reference_sphere"  # name of a workpiece in the scenario
    # ISO 10360-5: 25 points. Fewer takes the first n of the pattern (short test jobs).
    n_points: int = 25
    controller: str = "sequential"  # "sequential" (Ch. 5.3.1) or "coordinated"
    # Controller / estimator / logger update rate [Hz]. The stop on a trigger does not
    # wait for it (a direct-feedthrough interlock); 100 Hz keeps the Python cost low.
    control_rate: float = 100.0

    # --- Measurement module (Ch. 5.3.2) -------------------------------------------
    approach_distance: float = 2e-3  # start of the slow approach, off the surface [m]
    # Travel past the nominal surface before "probe did not trigger" is declared [m].
    # Must exceed the positioning error of the machine (hundreds of um with the
    # thesis prototype's lasers) and stay inside the stylus overtravel (5.5 mm).
    approach_overrun: float = 1e-3
    # Approach (first touch) speed [m/s]; the measured touch is the slow second one.
    approach_speed: float = 1e-3
    # The approach line is planned as straight segments of this length (one inverse
    # kinematics solve per segment end); within a segment the stage setpoints are
    # streamed at approach_speed, one small step per controller tick (Ch. 5.3.2's
    # "dividing the travel into several segments").
    segment_length: float = 0.5e-3  # [m]
    # Second, slower touch (the usual CMM double touch): after the first trigger the
    # probe backs off and touches again at touch_speed, so that the stop overshoot
    # (~12 um at 1 mm/s: v^2/2a + v x reaction time) falls below 0.05 um.
    # touch_speed = 0 records the first touch (the thesis's single touch).
    # With position commands only, the slow touch is a stream of small moves (one per
    # tick, touch_speed / control_rate = 0.05 um long); the overshoot is below one.
    touch_speed: float = 5e-6  # [m/s]
    # The slow part of the second touch starts this far before the last position at
    # which the first approach was still untriggered [m]; the back-off goes that far
    # again plus the preset's stage backlash (a reversal loses that much motion).
    touch_backoff: float = 3e-6
    touch_overrun: float = 50e-6  # slow touch gives up this far past the first stop [m]
    retract_distance: float = 2e-3  # retract along the normal after a touch [m]
    retract_speed: float = 4e-3  # back-off and retract, streamed along the approach line [m/s]
    n_average: int = 8  # laser samples averaged for a reading (at control_rate)

    # --- Movement (Ch. 5.3.1) -----------------------------------------------------
    # Transit between points: waypoints along the great circle from the retract point
    # to the next approach start, bulging out by transit_clearance in the middle, at
    # most transit_step apart; a move is subdivided further until the tip path the
    # stages really take (one stage at a time for "sequential") stays at least
    # min(approach_distance, retract_distance) / 2 off the nominal surface.
    transit_clearance: float = 1e-3  # [m]
    # How the stages make the open-loop transit moves: "coordinated" (all together, the
    # default for both controllers: the movement algorithm proper is the laser-corrected
    # positioning at each approach start) or "sequential" (one stage at a time, the
    # machine's way in Ch. 5.3.1; about 3x slower).
    transit_moves: str = "coordinated"
    # The transit ends this far outside the approach start (along the normal); the
    # laser-corrected positioning makes the last leg [m].
    preposition_distance: float = 0.5e-3
    transit_step: float = 4e-3  # [m]
    position_tolerance: float = 1e-6  # |z* - z| (sequential) or |tip error| (coordinated) [m]
    # Laser-correction iterations per stage (sequential) or per move (coordinated); the
    # thesis gives no limit. With the prototype's lasers the tolerance is never met.
    max_iterations: int = 5
    # Clamp on the laser-based correction of a stage command relative to the planned
    # height [m]: the law-of-cosines height estimate amplifies laser errors 10-70x
    # near the level pose; a correction larger than the stages' own error budget
    # (accuracy 90 um + backlash 45 um) is noise, not information. Default 0: the
    # positioning trusts the stages' counts (the planned heights), which positions the
    # prototype best: default job, 9 points, seed 1, approach start against its target
    # mean 39.6 um with 0 against 467.9 um with the thesis's correction (0.3e-3; the
    # lasers' noise and linearity, amplified, move the stages away). The thesis's
    # algorithm stays: set max_correction > 0 (e.g. 0.3e-3).
    max_correction: float = 0.0

    # --- Timeouts: every wait of the controller has one [s] -------------------------
    move_timeout: float = 120.0  # a single stage move or coordinated move
    stop_timeout: float = 2.0  # motors idle after a stop
    plan_timeout: float = 1.0  # the planner's answer
    sample_timeout: float = 2.0  # n_average valid laser samples at rest
    startup_timeout: float = 2.0  # first valid readings at the start

    # --- What the job believes about the workpiece (the nominal geometry) ----------
    # Offsets of the nominal sphere against the true workpiece of the scenario [m]:
    # zero in a normal run; a test sets them to provoke "probe never triggers".
    nominal_centre_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    nominal_radius_offset: float = 0.0

    # Tip estimator (analysis/estimators.py): "fused" (the default), "trilateration"
    # or "sequential"; its covariance uses the scenario's device error model.
    estimator: str = "default"
    # Backlash compensation in the estimator (systems/estimator.py): it tracks each
    # carriage inside the play with the play operator driven by the stage readings
    # and uses that height instead of the raw reading. The width is the preset's
    # machine.stage.backlash. Simulated: used only when the scenario's stage_backlash
    # component is on (with components.ideal or stage_backlash=false the simulated
    # stages have no play, and compensating one would add b/2 of error at every
    # reversal). On hardware the preset's value is always used.
    backlash_compensation: bool = True
    # Stylus ball radius the sphere fit compensates [m]: 0 = the preset's nominal radius;
    # a probe qualification (``microcmm simulate --qualify``) gives the effective one,
    # the nominal radius less the mean pre-travel (ISO 10360-5 practice).
    effective_ball_radius: float = 0.0
    # Standard uncertainty of that qualified radius [m] (the qualification fit's radius
    # uncertainty); enters every result's task uncertainty as an error common to the run.
    effective_ball_radius_u: float = 0.0
    max_sim_time: float = 0.0  # stop the simulation after this [s]; 0: estimated from the job

    def validate(self):
        def bad(name, why):
            raise ValueError(f"job field '{name}' = {getattr(self, name)!r}: {why}")

        import math

        for f in fields(self):  # NaN and inf slip through the range checks below
            v = getattr(self, f.name)
            vals = v if isinstance(v, list) else [v]
            if any(isinstance(x, float) and not math.isfinite(x) for x in vals):
                bad(f.name, "must be finite")
        if self.kind != "sphere":
            bad("kind", "only 'sphere' jobs are implemented")
        if not 0.0 <= self.effective_ball_radius < 0.05:
            bad("effective_ball_radius", "must be 0 (nominal) or a radius in metres below 0.05 m")
        if not 0.0 <= self.effective_ball_radius_u < 1e-3:
            bad("effective_ball_radius_u", "must be a standard uncertainty in metres in [0, 1e-3)")
        if self.controller not in CONTROLLERS:
            bad("controller", f"must be one of {CONTROLLERS}")
        if self.transit_moves not in CONTROLLERS:
            bad("transit_moves", f"must be one of {CONTROLLERS}")
        if not 1 <= self.n_points <= 25:
            bad("n_points", "must be 1..25 (the ISO 10360-5 pattern has 25)")
        if not 10.0 <= self.control_rate <= 2000.0:
            bad("control_rate", "must be in [10, 2000] Hz")
        for name in ("approach_distance", "approach_overrun", "retract_distance", "transit_clearance",
                     "transit_step", "segment_length", "preposition_distance"):
            if not 0 < getattr(self, name) < 0.05:
                bad(name, "must be in (0, 0.05) m (millimetres given?)")
        for name in ("touch_backoff", "touch_overrun"):
            if not 0 <= getattr(self, name) < 1e-3:
                bad(name, "must be in [0, 1e-3) m")
        for name in ("approach_speed", "retract_speed"):
            if not 0 < getattr(self, name) <= 4e-3:
                bad(name, "must be in (0, 4e-3] m/s (the stages' maximum speed)")
        if not 0 <= self.touch_speed <= self.approach_speed:
            bad("touch_speed", "must be in [0, approach_speed] m/s")
        if not 0 < self.position_tolerance < 1e-3:
            bad("position_tolerance", "must be in (0, 1e-3) m")
        if not 1 <= self.max_iterations <= 100:
            bad("max_iterations", "must be 1..100")
        if not 0 <= self.max_correction < 0.01:
            bad("max_correction", "must be in [0, 0.01) m")
        if not 1 <= self.n_average <= 1000:
            bad("n_average", "must be 1..1000")
        for name in ("move_timeout", "stop_timeout", "plan_timeout", "sample_timeout", "startup_timeout"):
            if not getattr(self, name) > 0:
                bad(name, "must be > 0 s")
        if self.estimator not in ("default", "", "fused", "trilateration", "sequential"):
            bad("estimator", "must be fused, trilateration or sequential")
        if len(self.nominal_centre_offset) != 3:
            bad("nominal_centre_offset", "needs 3 values [m]")
        if self.max_sim_time < 0:
            bad("max_sim_time", "must be >= 0 s")
        return self
