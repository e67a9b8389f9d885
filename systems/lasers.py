"""The three optoNCDT 1302 laser sensors as one LeafSystem (``OptoNcdtLasers``).

Ports (SI)
----------
in   legs (3, m)       true leg lengths l_i (from the plant)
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
Each sample applies the model of ``analysis.laser_model`` (linearity, Abbe and cosine
misalignment, white noise, 14-bit quantisation, range check). Both outputs are
state output ports. Error sources are switched by ``scenario.components``; the
fixed errors (linearity shape, misalignment) and the noise sequence are seeded
from ``scenario.random_seed``. With ``components.ideal`` the reading is exactly
l_i - d_i, still sampled at 750 Hz and still range-checked.
"""
import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from analysis import laser_model as lm


class OptoNcdtLasers(LeafSystem):
    """See the module docstring."""

    def __init__(self, machine, components, model, random_seed: int, initial_legs=None, tick: float = 1e-3):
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
        # [index of the next sample, 1 if a sensor was invalid at the last sample]
        self._g_k = self.DeclareDiscreteState(np.array([0.0, 1.0 if any(s0) else 0.0]))
        self._gi_dist, self._gi_status, self._gi_k = (
            int(self._g_dist), int(self._g_status), int(self._g_k))
        self._in = self.DeclareVectorInputPort("legs", 3)
        self.DeclareStateOutputPort("distance", self._g_dist)
        self.DeclareStateOutputPort("status", self._g_status)
        self.DeclarePeriodicDiscreteUpdateEvent(self.tick, 0.0, self._update)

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

    def _update(self, context, discrete_state):
        kv = context.get_discrete_state().value(self._gi_k)
        k_next = kv[0]
        # index of the latest sample due at or before now
        k = math.floor(context.get_time() * self.rate + 1e-9)
        if k < k_next:
            return  # no sample since the last tick
        legs = self._in.Eval(context).tolist()
        # Inlined ``reading`` for the three sensors (this runs 750 times per second).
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
                dist = context.get_discrete_state().value(self._gi_dist).tolist()
            out[i] = dist[i]  # hold the last valid value
            status[i] = float(st)
        discrete_state.get_mutable_value(self._gi_dist)[:] = out
        invalid = 1.0 if dist is not None else 0.0
        if invalid or kv[1] > 0.0:  # the status only changes when a sensor is (or was) invalid
            discrete_state.get_mutable_value(self._gi_status)[:] = status
        discrete_state.get_mutable_value(self._gi_k)[:] = [k + 1.0, invalid]
