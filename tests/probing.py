"""Scenario overrides the tests share (imported as ``from probing import FAST_PROBING``).

Faster probing than the default job (approach 1 mm at 2 mm/s, retract 1 mm; the default: 2 mm at
1 mm/s, 2 mm): less time per point, the same slow second touch that takes the reading."""

FAST_PROBING = ["job.approach_distance=1e-3", "job.approach_speed=2e-3", "job.retract_distance=1e-3"]
