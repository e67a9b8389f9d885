"""optoNCDT 1302 laser model: digital output, range, linearity, misalignment, noise.

Pure math (no Drake). SI units. Sources: seed 002 Appendix D-3 (datasheet),
Ch. 6.2.5 (Abbe error) and 6.2.6 (cosine error); DEVICES.md (digital format).

Reading model for one sensor, r_true = l - d (leg length minus dead distance):

    r = r_true + e_lin(r_true) + e_abbe(r_true) + e_cos(r_true) + noise

* linearity: a fixed smooth error curve per sensor whose largest magnitude over
  the range equals the datasheet linearity (a worst-case sensor; the shape is
  random, seeded);
* Abbe (Ch. 6.2.5): the beam is offset from the leg axis by ``offset`` and the
  runner's pitch relative to the beam varies along the rail (rail straightness),
  here linearly from -alpha to +alpha over the range: e = offset tan(alpha(r));
  the thesis's example, 0.2 mm and 50 arcsec, gives 48 nm;
* cosine (Ch. 6.2.6): a beam at angle theta to the leg reads r cos(theta):
  e = r (cos(theta) - 1); 85 arcsec at 250 mm gives about -21 nm;
* noise: white, sigma per sample at 750 Hz;
* quantisation: 14-bit word d = round((r / MR + 0.01) 16368 / 1.02), read back as
  x = (d 1.02 / 16368 - 0.01) MR: a step of MR 1.02 / 16368 (12.46 um for the
  -200 model). Valid words are 161 (start of range) to 16207 (end of range).

Out of range the sensor sends an error word instead: 16372 too close (r < 0),
16374 too far (r > MR), 16370 no object (r > MR + ``no_object_beyond``).
"""

import math

import numpy as np

ERR_NO_OBJECT = 16370
ERR_TOO_CLOSE = 16372
ERR_TOO_FAR = 16374
ERR_CANNOT_EVALUATE = 16376
ERR_LASER_OFF = 16378
ERR_TRIGGER_TOO_FAST = 16380
DIGITAL_FIRST_VALID = 161
DIGITAL_LAST_VALID = 16207
DIGITAL_SCALE = 16368 / 1.02  # counts per measuring range (plus the 1 % offset)


def quantisation_step(measuring_range: float) -> float:
    """Size of one digital step [m]: MR * 1.02 / 16368."""
    return measuring_range * 1.02 / 16368


def to_digital(r: float, measuring_range: float) -> int:
    """14-bit word of a reading r [m] (not range-checked)."""
    return int(round((r / measuring_range + 0.01) * DIGITAL_SCALE))


def from_digital(word: int, measuring_range: float) -> float:
    """Reading [m] of a 14-bit word (DEVICES.md conversion)."""
    return (word * 1.02 / 16368 - 0.01) * measuring_range


def encode_word(word: int) -> bytes:
    """Two-byte wire format: high byte 1 D13..D7, low byte 0 D6..D0."""
    return bytes([0x80 | ((word >> 7) & 0x7F), word & 0x7F])


def range_status(r: float, measuring_range: float, no_object_beyond: float) -> int:
    """Error code for an (unquantised) reading r, 0 if inside [0, MR]."""
    if r < 0.0:
        return ERR_TOO_CLOSE
    if r > measuring_range + no_object_beyond:
        return ERR_NO_OBJECT
    if r > measuring_range:
        return ERR_TOO_FAR
    return 0


def digital_status(word: int) -> int:
    """Error code for a quantised word: too close / too far outside 161..16207."""
    if word < DIGITAL_FIRST_VALID:
        return ERR_TOO_CLOSE
    if word > DIGITAL_LAST_VALID:
        return ERR_TOO_FAR
    return 0


class LinearityProfile:
    """Fixed smooth linearity error over [0, MR] for n sensors, max |e| = bound.

    Sum of a few seeded sines, normalised on a grid; evaluated by linear
    interpolation in plain Python (three scalars per sample).
    """

    def __init__(self, rng, n: int, measuring_range: float, bound: float, grid: int = 2001, harmonics: int = 4):
        self.mr = float(measuring_range)
        s = np.linspace(0.0, 1.0, grid)
        tables = []
        for _ in range(n):
            amp = rng.uniform(0.2, 1.0, harmonics) / np.arange(1, harmonics + 1)
            phase = rng.uniform(0, 2 * np.pi, harmonics)
            e = sum(a * np.sin(np.pi * (k + 1) * s + ph) for k, (a, ph) in enumerate(zip(amp, phase)))
            e = bound * e / np.abs(e).max() if bound > 0 else np.zeros_like(s)
            tables.append(e.tolist())
        self._tables = tables
        self._n = grid - 1

    def __call__(self, i: int, r: float) -> float:
        u = r / self.mr * self._n
        if u <= 0.0:
            return self._tables[i][0]
        if u >= self._n:
            return self._tables[i][-1]
        k = int(u)
        f = u - k
        tab = self._tables[i]
        return tab[k] + f * (tab[k + 1] - tab[k])

    def values(self, i: int) -> np.ndarray:
        return np.asarray(self._tables[i])


def abbe_error(r: float, measuring_range: float, offset: float, alpha_end: float) -> float:
    """offset * tan(alpha(r)), alpha linear from -alpha_end (r = 0) to +alpha_end (r = MR)."""
    return offset * math.tan(alpha_end * (2.0 * r / measuring_range - 1.0))


def cosine_error(r: float, theta: float) -> float:
    """r (cos(theta) - 1) (Ch. 6.2.6)."""
    return r * (math.cos(theta) - 1.0)


class CounterNormals:
    """Reproducible standard normals indexed by a sample counter (no RNG state).

    Two seeded tables of coprime lengths are combined: the sequence repeats only
    after about 1.07e9 samples (16 days at 750 Hz). One sample of all channels is two list look-ups.
    """

    N1, N2 = 32768, 32749

    def __init__(self, seed, channels: int):
        rng = np.random.default_rng(seed)
        s = 1.0 / math.sqrt(2.0)
        self._rows_a = (s * rng.standard_normal((self.N1, channels))).tolist()
        self._rows_b = (s * rng.standard_normal((self.N2, channels))).tolist()

    def __call__(self, channel: int, k: int) -> float:
        return self._rows_a[k % self.N1][channel] + self._rows_b[k % self.N2][channel]

    def rows(self, k: int):
        """(row_a, row_b): sample k of channel c is row_a[c] + row_b[c]."""
        return self._rows_a[k % self.N1], self._rows_b[k % self.N2]
