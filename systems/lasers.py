"""The three optoNCDT 1302 laser sensors as one LeafSystem (``OptoNcdtLasers``).

Ports (SI)
----------
in   legs (3, m)       true leg lengths l_i (from the plant)
in   legs_history      (history mode, instead of legs) ``LegsHistory``'s output,
                       1 + 3 n: tick count, legs at the last n ticks
out  distance (3, m)   latest reading r_i = l_i - d_i plus the sensor's errors,
                       held at the last valid value while invalid
out  status (3)        0 valid, else the optoNCDT error code (16370 no object,
                       16372 too close, 16374 too far)

The sensors sample at the measuring rate (750 Hz): sample k is taken at
t_k = k / 750 s. The multibody plant is discrete (its state is constant
between its steps), so the sample at t_k sees the legs the plant holds until
its next step, which is exactly what an update at that step reads. The system
therefore runs one periodic update per plant step (``tick``, default 1 ms,
aligned with the plant) that takes the latest sample due since the previous
tick: the reading appears at most one tick after its sampling instant (the
sensor's own output latency is of that order), and the simulator takes no
extra steps between plant steps. (In the kinematic station the carriages move
continuously: there the sample sees the legs at the tick, <= 1 ms later, i.e.
<= 4 um at full speed, a third of the 14-bit step.)

History mode (``history = n`` >= 2, the multibody station's): the same samples
and values with far fewer Python calls. A C++ shift register (``LegsHistory``,
one discrete update per tick, no Python) keeps the legs of the last n ticks and
a tick count; the outputs (computed when read) fold the ticks not yet in the
state into it, and an update every n ticks stores the folded state. Readers
see bit for bit what the per-tick update would have published (a test compares
them through out-of-range spells). When the last sample is valid on all three
sensors only that one sample is computed (it replaces every reading and the
status is 0); otherwise every pending sample is, for the held values.

Each sample applies the model of ``analysis.laser_model`` (linearity, Abbe and cosine
misalignment, white noise, 14-bit quantisation, range check). Both outputs are
state output ports (history mode: computed from the state and the register when
read). Error sources are switched by ``scenario.components``; the
fixed errors (linearity shape, misalignment) and the noise sequence are seeded
from ``scenario.random_seed``. With ``components.ideal`` the reading is exactly
l_i - d_i, still sampled at 750 Hz and still range-checked.
"""
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem, ValueProducer

from analysis import laser_model as lm


class OptoNcdtLasers(LeafSystem):
    """See the module docstring."""

    def __init__(self, machine, components, model, random_seed: int, initial_legs=None, tick: float = 1e-3,
                 history: int = 0):
        super().__init__()
        las = machine.laser
        self.mr = float(las.measuring_range)
        self.period = 1.0 / float(las.rate)
        self.rate = float(las.rate)
        self.tick = float(tick)
        self._d = machine.d.tolist()
        self._no_obj = float(model.no_object_beyond)
        rng = np.random.default_rng([int(random_seed), 0x1A5E])
        self._lin = lm.LinearityProfile(rng, 3, self.mr, float(las.linearity))
        offset = rng.uniform(-model.abbe_offset, model.abbe_offset, 3)
        alpha = rng.uniform(-model.abbe_angle, model.abbe_angle, 3)
        theta = rng.uniform(0.0, model.cosine_angle, 3)
        self.misalignment = {"offset": offset, "alpha": alpha, "theta": theta}
        self._offset, self._alpha, self._theta = offset.tolist(), alpha.tolist(), theta.tolist()
        self._noise = lm.CounterNormals([int(random_seed), 0x1A5F], 3)
        sigma = model.noise_sigma if model.noise_sigma >= 0 else 0.5 * las.resolution_750hz
        self.sigma = float(sigma) if components.on("laser_noise") else 0.0
        self._use_lin = components.on("laser_linearity")
        self._use_mis = components.on("laser_misalignment")
        self._quant = components.on("laser_quantisation")
        self._build_table()

        r0 = [0.0] * 3
        s0 = [float(lm.ERR_NO_OBJECT)] * 3
        if initial_legs is not None:
            r0, s0 = [], []
            for i in range(3):
                r, s = self.reading(i, float(initial_legs[i]), None)
                r0.append(r if s == 0 else 0.0)
                s0.append(float(s))
        self._g_dist = self.DeclareDiscreteState(np.array(r0))
        self._g_status = self.DeclareDiscreteState(np.array(s0))
        # [index of the next sample, 1 if a sensor was invalid at the last sample,
        #  (history mode) ticks folded into the state]
        kv0 = [0.0, 1.0 if any(s0) else 0.0] + ([0.0] if history else [])
        self._g_k = self.DeclareDiscreteState(np.array(kv0))
        self._gi_dist, self._gi_status, self._gi_k = (
            int(self._g_dist), int(self._g_status), int(self._g_k))
        self.history = int(history)
        if not self.history:
            self._in = self.DeclareVectorInputPort("legs", 3)
            self.DeclareStateOutputPort("distance", self._g_dist)
            self.DeclareStateOutputPort("status", self._g_status)
            self.DeclarePeriodicDiscreteUpdateEvent(self.tick, 0.0, self._update)
            return
        # History mode: the legs of the last ``history`` ticks arrive from a C++ shift
        # register (``LegsHistory``); the outputs fold the ticks not yet in the state
        # into it when they are read, and a periodic update every ``history`` ticks
        # stores the folded state (the same samples, the same values, far fewer
        # Python calls).
        if self.history < 2:
            raise ValueError(f"history = {history!r}: use 0 (one update per tick) or >= 2 ticks")
        self._in = self.DeclareVectorInputPort("legs_history", 1 + 3 * self.history)
        prereq = {self.xd_ticket(), self._in.ticket()}
        self._folded = self.DeclareCacheEntry(
            "readings folded up to the last tick",
            ValueProducer(allocate=lambda: AbstractValue.Make(None), calc=self._calc_folded),
            prerequisites_of_calc=prereq)
        folded = {self._folded.ticket()}
        self.DeclareVectorOutputPort("distance", 3, self._calc_distance, prerequisites_of_calc=folded)
        self.DeclareVectorOutputPort("status", 3, self._calc_status, prerequisites_of_calc=folded)
        self.DeclarePeriodicDiscreteUpdateEvent(self.history * self.tick, 0.0, self._update_history)

    def fixed_error(self, i: int, r: float) -> float:
        """Deterministic error of sensor i at reading r [m]: linearity + Abbe + cosine."""
        e = 0.0
        if self._use_lin:
            e += self._lin(i, r)
        if self._use_mis:
            e += lm.abbe_error(r, self.mr, self._offset[i], self._alpha[i]) + lm.cosine_error(r, self._theta[i])
        return e

    def _build_table(self, n: int = 4000):
        """The fixed errors tabulated over [0, MR] (linear interpolation; flat outside)."""
        self._tn = n
        self._tab = [[self.fixed_error(i, self.mr * k / n) for k in range(n + 1)] for i in range(3)]
        self._has_fixed = self._use_lin or self._use_mis

    def _fixed(self, i: int, r: float) -> float:
        u = r / self.mr * self._tn
        tab = self._tab[i]
        if u <= 0.0:
            return tab[0]
        if u >= self._tn:
            return tab[-1]
        k = int(u)
        return tab[k] + (u - k) * (tab[k + 1] - tab[k])

    def reading(self, i: int, leg: float, k):
        """(reading [m], status) of sensor i for a true leg length; k = sample index (None: no noise)."""
        r = leg - self._d[i]
        if self._has_fixed:
            r += self._fixed(i, r)
        if k is not None and self.sigma > 0.0:
            r += self.sigma * self._noise(i, k)
        if self._quant:
            word = int(round((r / self.mr + 0.01) * lm.DIGITAL_SCALE))
            if lm.DIGITAL_FIRST_VALID <= word <= lm.DIGITAL_LAST_VALID:
                return (word * 1.02 / 16368 - 0.01) * self.mr, 0
            if word < lm.DIGITAL_FIRST_VALID:
                return r, lm.ERR_TOO_CLOSE
            return r, (lm.ERR_NO_OBJECT if r > self.mr + self._no_obj else lm.ERR_TOO_FAR)
        return r, lm.range_status(r, self.mr, self._no_obj)

    def _sample(self, legs, k: int, held):
        """Sample k of the three sensors for the true legs: (readings, status, any invalid).

        An invalid sensor keeps its last valid reading: ``held()`` returns those
        (called only when a sensor is invalid). Inlined ``reading`` (750 Hz).
        """
        d, mr, tn, sigma, quant = self._d, self.mr, self._tn, self.sigma, self._quant
        if sigma > 0.0:
            na, nb = self._noise.rows(k)
        dist = None
        status = [0.0, 0.0, 0.0]
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            r = legs[i] - d[i]
            if self._has_fixed:
                u = r / mr * tn
                tab = self._tab[i]
                if u <= 0.0:
                    r += tab[0]
                elif u >= tn:
                    r += tab[-1]
                else:
                    j = int(u)
                    r += tab[j] + (u - j) * (tab[j + 1] - tab[j])
            if sigma > 0.0:
                r += sigma * (na[i] + nb[i])
            if quant:
                word = int(round((r / mr + 0.01) * lm.DIGITAL_SCALE))
                if lm.DIGITAL_FIRST_VALID <= word <= lm.DIGITAL_LAST_VALID:
                    out[i] = (word * 1.02 / 16368 - 0.01) * mr
                    continue
                st = lm.ERR_TOO_CLOSE if word < lm.DIGITAL_FIRST_VALID else (
                    lm.ERR_NO_OBJECT if r > mr + self._no_obj else lm.ERR_TOO_FAR)
            else:
                st = lm.range_status(r, mr, self._no_obj)
                if st == 0:
                    out[i] = r
                    continue
            if dist is None:
                dist = held()
            out[i] = dist[i]  # hold the last valid value
            status[i] = float(st)
        return out, status, dist is not None

    def _update(self, context, discrete_state):
        kv = context.get_discrete_state().value(self._gi_k)
        # index of the latest sample due at or before now
        k = math.floor(context.get_time() * self.rate + 1e-9)
        if k < kv[0]:
            return EventStatus.DidNothing()  # no sample since the last tick
        legs = self._in.Eval(context).tolist()
        out, status, invalid = self._sample(
            legs, k, lambda: context.get_discrete_state().value(self._gi_dist).tolist())
        discrete_state.get_mutable_value(self._gi_dist)[:] = out
        if invalid or kv[1] > 0.0:  # the status only changes when a sensor is (or was) invalid
            discrete_state.get_mutable_value(self._gi_status)[:] = status
        discrete_state.get_mutable_value(self._gi_k)[:] = [k + 1.0, 1.0 if invalid else 0.0]

    # ------------------------------------------------------------ history mode
    def _fold(self, context):
        """(distance, status, [next sample, invalid, ticks]) with every tick of the history folded in.

        Tick j (time j * tick) takes the latest sample due by then, as ``_update``
        does at that tick, with the legs the register stored at that tick.
        """
        u = self._in.Eval(context).tolist()
        dv = context.get_discrete_state()
        k_next, invalid, done = dv.value(self._gi_k).tolist()
        dist = dv.value(self._gi_dist).tolist()
        status = dv.value(self._gi_status).tolist()
        c, done = int(u[0]), int(done)
        if c - done > self.history:
            raise RuntimeError(f"lasers: {c - done} ticks to fold, the history holds {self.history}")
        tick, rate = self.tick, self.rate
        if c <= done:
            return dist, status, [k_next, invalid, float(c)]
        k_last = math.floor((c - 1) * tick * rate + 1e-9)
        if k_last < k_next:
            return dist, status, [k_next, invalid, float(c)]  # no sample since the state
        # A sample with every sensor valid replaces all three readings and leaves the
        # status at 0 (a flag of 0 means a status of 0), so then only the last sample
        # counts: taken at the first tick at which its index was due.
        j = c - 1
        while j > done and math.floor((j - 1) * tick * rate + 1e-9) == k_last:
            j -= 1
        o = 1 + 3 * (c - 1 - j)
        out, st, inv = self._sample(u[o:o + 3], k_last, lambda: dist)
        if not inv:
            return out, [0.0, 0.0, 0.0], [k_last + 1.0, 0.0, float(c)]
        # An invalid sensor at the last sample: the held readings need every sample.
        for j in range(done, c):
            k = math.floor(j * tick * rate + 1e-9)
            if k < k_next:
                continue
            o = 1 + 3 * (c - 1 - j)
            held = dist
            out, st, inv = self._sample(u[o:o + 3], k, lambda: held)
            dist = out
            if inv or invalid > 0.0:
                status = st
            invalid = 1.0 if inv else 0.0
            k_next = k + 1.0
        return dist, status, [k_next, invalid, float(c)]

    def _calc_folded(self, context, value):
        value.set_value(self._fold(context))

    def _calc_distance(self, context, out):
        out.SetFromVector(self._folded.Eval(context)[0])

    def _calc_status(self, context, out):
        out.SetFromVector(self._folded.Eval(context)[1])

    def _update_history(self, context, discrete_state):
        dist, status, kv = self._folded.Eval(context)
        discrete_state.get_mutable_value(self._gi_dist)[:] = dist
        discrete_state.get_mutable_value(self._gi_status)[:] = status
        discrete_state.get_mutable_value(self._gi_k)[:] = kv


def LegsHistory(n: int, tick: float, size: int = 3):
    """C++ shift register for the lasers' history mode (no Python at the tick).

    A discrete AffineSystem (period ``tick``, offset 0) with state = output
    [ticks so far, input at the last tick, at the tick before, ..., n ticks
    back]; at each tick the input enters the first slot and the others move
    one slot down (multiplications by exact ones and zeros: the values are
    copied bit for bit).
    """
    from pydrake.systems.primitives import AffineSystem

    dim = 1 + size * n
    A = np.zeros((dim, dim))
    B = np.zeros((dim, size))
    f0 = np.zeros(dim)
    A[0, 0] = 1.0
    f0[0] = 1.0
    B[1:1 + size] = np.eye(size)
    for i in range(1, n):
        A[1 + size * i:1 + size * (i + 1), 1 + size * (i - 1):1 + size * i] = np.eye(size)
    sys = AffineSystem(A, B, f0, np.eye(dim), np.zeros((dim, size)), np.zeros(dim), float(tick))
    sys.set_name("legs_history")
    return sys
