"""Zaber T-LSR300A stage model: trapezoidal moves, quantisation, backlash, errors.

Pure math (no Drake). SI units: m, s, N. The LeafSystem ``systems.motors.ZaberStages``
calls these functions once per update for each of the three stages; they are
scalar (plain floats): for three stages plain Python is faster than numpy.

Motion (Appendix D-2, DEVICES.md): a move is time-optimal under the configured
speed v and acceleration a (both limited by the datasheet: 4 mm/s), ending at
rest: a trapezoid (or a triangle for short moves). From rest over a distance D
it lasts ``trapezoid_duration(D, v, a)`` = D/v + v/a if D >= v^2/a, else
2 sqrt(D/a). A new target during a move re-plans from the current position and
velocity (decelerating first if the stage must reverse or would overshoot).

Errors between what the stage believes (its microstep count) and where its
carriage is (the "true" position), each switchable:

* microstep quantisation: the count is an integer of 0.09921875 um steps;
* travel-dependent positioning error (thesis Ch. 6.2.8, Fig. 50: the error grows
  with the distance travelled and with the number of moves): a lead-screw scale
  error ``s (z - z_home)`` (``|s|`` <= accuracy / travel) plus an error per
  move, ``bias + N(0, sigma)``, that accumulates until the next homing;
* backlash: a play (dead band) of width b between nut and screw: the carriage
  follows the screw only once the screw has taken up the play, so a reversal
  loses b of motion;
* thrust limit: the available thrust falls from the peak thrust at rest to the
  continuous thrust at full speed (linear estimate of the datasheet chart); a
  load above it stalls the motor: the carriage stops while the count runs on
  (lost steps), and the lost motion stays until the next homing.
"""

import math

import numpy as np

G = 9.81  # [m/s^2]
N_SEG = 4  # a plan has at most four constant-acceleration segments


def trapezoid_duration(distance: float, speed: float, accel: float) -> float:
    """Duration of a move from rest to rest over ``distance`` [s]."""
    d = abs(distance)
    if d == 0.0:
        return 0.0
    if d >= speed * speed / accel:
        return d / speed + speed / accel
    return 2.0 * math.sqrt(d / accel)


def plan_move(p0: float, v0: float, p1: float, vmax: float, amax: float):
    """Time-optimal profile from (p0, v0) to rest at p1.

    Returns (durations, accelerations): two lists of N_SEG floats (unused
    segments have zero duration). |v| <= max(vmax, |v0|), |a| <= amax.
    """
    durs, accs = [], []
    d = p1 - p0
    if v0 != 0.0:
        stop = v0 * v0 / (2.0 * amax)
        if d * v0 < 0.0 or stop > abs(d) * (1.0 + 1e-12) + 1e-15:
            t = abs(v0) / amax
            a = -math.copysign(amax, v0)
            durs.append(t)
            accs.append(a)
            p0 += 0.5 * v0 * t
            v0 = 0.0
            d = p1 - p0
    if d != 0.0:
        s = 1.0 if d > 0 else -1.0
        D = abs(d)
        u = max(0.0, min(s * v0, vmax))
        vp = math.sqrt(amax * D + 0.5 * u * u)
        if vp > vmax:
            vp = vmax
            t1 = (vmax - u) / amax
            d1 = (vmax * vmax - u * u) / (2.0 * amax)
            t3 = vmax / amax
            d3 = 0.5 * vmax * t3
            t2 = max(0.0, (D - d1 - d3) / vmax)
        else:
            t1 = (vp - u) / amax
            t2 = 0.0
            t3 = vp / amax
        durs += [t1, t2, t3]
        accs += [s * amax, 0.0, -s * amax]
    while len(durs) < N_SEG:
        durs.append(0.0)
        accs.append(0.0)
    return durs, accs


def eval_plan(tau: float, p0: float, v0: float, durs, accs, p_end: float):
    """Position, velocity and acceleration ``tau`` seconds into a plan.

    Returns (p, v, a, done). After the last segment p = p_end exactly, v = 0.
    """
    p, v = p0, v0
    for k in range(N_SEG):
        dk = durs[k]
        if tau < dk:
            a = accs[k]
            return p + v * tau + 0.5 * a * tau * tau, v + a * tau, a, False
        a = accs[k]
        p += v * dk + 0.5 * a * dk * dk
        v += a * dk
        tau -= dk
    return p_end, 0.0, 0.0, True


def plan_length(durs) -> float:
    return sum(durs)


def quantise(z: float, z_home: float, step: float) -> float:
    """Nearest microstep position [m] (the count times the step, from home)."""
    return z_home + round((z - z_home) / step) * step


def play(y_prev: float, x: float, backlash: float) -> float:
    """Backlash (play operator): follower position y given driver position x."""
    h = 0.5 * backlash
    if y_prev < x - h:
        return x - h
    if y_prev > x + h:
        return x + h
    return y_prev


def play_operator(y_prev, x, backlash):
    """Backlash play operator, vectorised: the carriage height after the driver moved to x.

    ``y_prev`` [m] is the carriage (follower) height before the motion, ``x`` [m]
    the driver's position after it (the stage's believed height, its microstep
    count times the microstep), ``backlash`` [m] the full width b of the play
    (scalar or per stage; 0 = no play: y = x). Returns the new carriage height
    y = clamp(y_prev, x - b/2, x + b/2) [m], an array of the broadcast shape
    (three stages: shape (3,)).

    Exact for a driver that moved monotonically from the position belonging to
    ``y_prev`` to ``x``: the carriage stays put until the nut has taken up the
    play, then lags the driver by b/2. A reversal inside the interval (out to
    an extremum e and back to x) is not seen: the result is then off by at
    most min(b, the excursion of e beyond the interval's end positions) [m]
    (the play operator is 1-Lipschitz in the sup norm of its input path).
    Same law as the scalar ``play`` and as the stage model in
    ``systems.motors`` (which applies it to the nominal carriage height, i.e.
    the count plus the positioning error).
    """
    y_prev = np.asarray(y_prev, dtype=float)
    x = np.asarray(x, dtype=float)
    h = 0.5 * np.asarray(backlash, dtype=float)
    return np.minimum(np.maximum(y_prev, x - h), x + h)


def thrust_available(speed: float, vmax: float, peak: float, continuous: float) -> float:
    """Thrust the stepper can deliver at ``speed`` [N] (linear estimate of the chart)."""
    f = min(abs(speed) / vmax, 1.0) if vmax > 0 else 0.0
    return peak - (peak - continuous) * f


def draw_stage_errors(rng, n: int, scale_bound: float, per_move_bias: float):
    """Fixed error parameters of n stages: scale errors and per-move bias signs."""
    scale = rng.uniform(-scale_bound, scale_bound, size=n)
    bias = per_move_bias * rng.choice([-1.0, 1.0], size=n)
    return scale, bias
