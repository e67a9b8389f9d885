"""A late probe trigger never makes a wrong point silently (the double touch of systems/executor.py).

On the hardware station the trigger reaches the executor through the relay line, the driver's
thread and the adapter tick (emulated: also the emulator's thread and an RFC 2217 socket); under CPU
load it once came ~0.13 s late, and the sphere's pole came out 266 um deep with nothing flagged
(tests/test_ippdme_hardware.py). Here the latency is injected, deterministically, between the
kinematic station's ``probe.triggered`` and the executor (``build_job_diagram(interpose=...)``: the
executor's stop interlock sees the same late signal, as on the machine). The pole of the sphere is
measured after Home with the faster probing of the I++ sphere tests (approach 1 mm at 2 mm/s,
retract 1 mm). Before the fix the late first trigger put the slow-touch start beyond the surface:
either the stale trigger of the already deflected probe arrived just after the slow part began and
was recorded as the slow touch's (z -247 um against the on-time point at 0.133 s late; -47 um at
60 ms), or the two restarts ran out and the third fast re-touch (4 mm/s, ~0.17 mm stop overtravel)
was recorded (-180 um for a single trigger 0.3 s late); both as "done", touches = 2. And a release
seen late at the end of the back-off was the fault "probe still triggered".
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.framework import LeafSystem

from probing import FAST_PROBING  # noqa: E402 (tests/probing.py)

IPP_FAST = ["plant=kinematic", *FAST_PROBING]


class LateTrigger(LeafSystem):
    """``probe.triggered`` delayed by ``delay`` [s] (sampled every ``dt``). ``once``: only the first
    rising edge comes late (a single stall); from then on the signal passes through."""

    def __init__(self, delay: float, once: bool = False, dt: float = 1e-3):
        super().__init__()
        self.once = once
        n = int(round(delay / dt)) + 1
        self._u = self.DeclareVectorInputPort("u", 1)
        # [u(t), u(t - dt), ..., u(t - (n - 1) dt), released]
        self._x = self.DeclareDiscreteState(np.zeros(n + 1))
        self.DeclareVectorOutputPort("y", 1, self._calc, prerequisites_of_calc={self.discrete_state_ticket(self._x)})
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._update)

    def _calc(self, context, out):
        x = context.get_discrete_state(self._x).value()
        out.SetFromVector([x[0] if x[-1] > 0.5 else x[-2]])

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._x).value().copy()
        x[1:-1] = x[:-2].copy()
        x[0] = self._u.Eval(context)[0]
        if self.once and x[-2] > 0.5:
            x[-1] = 1.0
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)


def _measure_pole(delay: float, once: bool = False, t_max: float = 120.0):
    """Home, then PtMeas at the sphere's pole, with the trigger ``delay`` s late.
    Returns (controller state at the end, the point's true ball centre or None, nominal)."""
    from analysis.machine import load_machine
    from diagrams import job as J
    from diagrams.program import load_program, plan_features
    from diagrams.program_run import scenario_with_part
    from diagrams.scenario import load_scenario
    from systems import commands as C

    program = load_program("sphere")
    sc = scenario_with_part(load_scenario(None, overrides=IPP_FAST), program)
    m = load_machine(sc.machine)
    rb = float(m.probe.stylus_ball_radius)
    plan = plan_features(program, rb)[0]
    n = plan.normals[0]
    assert n[2] > 0.999  # the pole
    nominal = plan.surface[0] + rb * n
    cmds = [C.Home(id=1), C.PtMeas(id=2, nominal=tuple(nominal), direction=tuple(-n))]

    def interpose(builder, station):
        if delay <= 0:
            return {}
        late = builder.AddNamedSystem("late_trigger", LateTrigger(delay, once))
        builder.Connect(station.GetOutputPort("probe.triggered"), late.get_input_port(0))
        return {"probe.triggered": late.get_output_port(0)}

    parts = J.build_job_diagram(sc, None, plant="kinematic", interpose=interpose, commands=cmds)
    run = J.JobRun(parts)
    run.sim.Initialize()
    c, cctx = parts.controller, run.cctx
    tip_port = parts.station.GetOutputPort("sim.tip_position")
    sctx = parts.station.GetMyContextFromRoot(run.ctx)
    true_tip, t = None, 0.0
    while t < t_max:
        t += 0.05
        run.sim.AdvanceTo(t)
        s = c.state(cctx)
        if s.points and true_tip is None:  # recorded at rest: the stages are still there
            true_tip = tip_port.Eval(sctx).copy()
        if s.mode.name == "FAULT" or (s.mode.name == "IDLE" and s.cmd is None and not s.pending and t > 1.0):
            break
    return c.state(cctx), true_tip, nominal


@pytest.fixture(scope="module")
def on_time():
    s, true_tip, _ = _measure_pole(0.0)
    assert s.mode.name == "IDLE" and not s.fault and len(s.points) == 1
    return s.points[0], true_tip


@pytest.mark.parametrize("delay, once", [(0.133, False), (0.3, True)], ids=["133ms", "300ms-once"])
def test_late_trigger_still_gives_the_right_point(on_time, delay, once):
    ref, ref_true = on_time
    s, true_tip, nominal = _measure_pole(delay, once)
    assert s.mode.name == "IDLE" and not s.fault, s.fault
    assert len(s.points) == 1
    p = s.points[0]
    assert p.touches == 2
    # The point is the slow touch's, as without the delay: its own latency adds touch_speed x delay
    # (5 um/s x 0.3 s = 1.5 um); the rest is the lasers' noise of another reading (~1 um).
    d = p.tip - ref.tip
    assert np.all(np.abs(d) < 4e-6), d * 1e6
    assert s.early >= 1  # the late first trigger put the slow-touch start beyond the surface: restarted
    # and the true ball centre at the reading is where it was without the delay (the stylus is not
    # deflected by a fast touch's overtravel)
    assert np.linalg.norm(true_tip - ref_true) < 3e-6, (true_tip - ref_true) * 1e6
    ev = [e for e in s.events if e.id == 2]
    assert ev[-1].status == "done"


def test_restarts_used_up_fail_the_ptmeas_with_the_reason(monkeypatch):
    from systems.executor import MeasurementExecutor

    monkeypatch.setattr(MeasurementExecutor, "MAX_EARLY", 0)  # no restart allowed
    s, _, _ = _measure_pole(0.133)
    assert s.mode.name == "FAULT" and not s.points
    assert "probe triggered before the slow touch began" in s.fault and "no point recorded" in s.fault, s.fault
    ev = [e for e in s.events if e.id == 2]
    assert ev[-1].status == "failed" and "slow touch" in ev[-1].reason


def test_a_release_that_arrives_late_at_the_end_of_the_backoff_is_waited_for(on_time):
    """0.2 s late: the first touch stops ~0.45 mm past the contact, the back-off's 1 mm stream ends
    before the release is seen; at rest the executor waits TRIGGER_LATENCY for it (before: the
    fault "probe still triggered after moving 1000.0 um off the surface")."""
    s, _, _ = _measure_pole(0.2, t_max=60.0)
    assert not s.fault and len(s.points) == 1, s.fault
    assert np.all(np.abs(s.points[0].tip - on_time[0].tip) < 4e-6), (s.points[0].tip - on_time[0].tip) * 1e6
    assert math.isfinite(s.s_rel)  # the back-off saw the release (late)
