"""Point logger: appends each measured point to a CSV file as it is taken.

A LeafSystem with a periodic publish at the controller's rate (the same
instants as the controller's updates, after them) and a forced publish (the
job forces one at the end). Each new ``MeasuredPoint`` in the controller's
``points`` output is written as one row, the file is flushed and fsync'ed at
once: a crash or a fault later loses no point. Constructing the logger does no
I/O: its initialization event (``Simulator.Initialize``) creates the file with
its header (an existing file is replaced), or, with ``resume``, keeps an existing
file and appends to it.

Optional input ``true_tip`` (simulation only: ``sim.tip_position``): the true
ball centre at the instant the point is logged, for the error columns. On the
machine it is left unconnected and the ``true_*`` columns are empty.

``set_journal(path)`` (the hardware job: ``points.journal``): a write-ahead journal of the
points file, appended and fsync'ed around each row: ``begin N`` before point N's row is
written, ``end N`` once it is on disk. After a kill the journal says what points.csv must
hold: its last record ``end N``: exactly N rows; ``begin N``: N - 1 or N (``journal_bounds``).

A second file (``positioning.csv``) logs each completed laser-corrected move
(target, believed tip, true tip when known): the movement algorithm's accuracy.

Columns (mm, um, s; every column carries its unit):
point, t_s, x_mm, y_mm, z_mm, true_x_mm, true_y_mm, true_z_mm, err_x_um, err_y_um,
err_z_um, sigma_x_um, sigma_y_um, sigma_z_um, cov_xx_um2, cov_xy_um2, cov_xz_um2,
cov_yy_um2, cov_yz_um2, cov_zz_um2, nominal_x_mm, nominal_y_mm, nominal_z_mm,
dir_x, dir_y, dir_z, za_mm, zb_mm, zc_mm, ra_mm, rb_mm, rc_mm, n_samples,
chain_x_mm, chain_y_mm, chain_z_mm, t_start_s, moves, touches, estimator,
carriage_a_mm, carriage_b_mm, carriage_c_mm (the pivot heights the estimate used:
za..zc backlash-compensated by the estimator; equal to them without compensation)
"""
from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import EventStatus, LeafSystem

from systems.controller_records import Records

POINT_COLUMNS = [
    "point", "t_s", "x_mm", "y_mm", "z_mm", "true_x_mm", "true_y_mm", "true_z_mm", "err_x_um", "err_y_um",
    "err_z_um", "sigma_x_um", "sigma_y_um", "sigma_z_um", "cov_xx_um2", "cov_xy_um2", "cov_xz_um2",
    "cov_yy_um2", "cov_yz_um2", "cov_zz_um2", "nominal_x_mm", "nominal_y_mm", "nominal_z_mm", "dir_x",
    "dir_y", "dir_z", "za_mm", "zb_mm", "zc_mm", "ra_mm", "rb_mm", "rc_mm", "n_samples", "chain_x_mm",
    "chain_y_mm", "chain_z_mm", "t_start_s", "moves", "touches", "estimator", "carriage_a_mm", "carriage_b_mm",
    "carriage_c_mm",
]
POSITIONING_COLUMNS = [
    "point", "t_s", "target_x_mm", "target_y_mm", "target_z_mm", "believed_x_mm", "believed_y_mm",
    "believed_z_mm", "true_x_mm", "true_y_mm", "true_z_mm", "error_um", "believed_error_um", "iterations",
    "duration_s", "strategy",
]


def _f(v, scale=1.0) -> str:
    v = float(v)
    return "" if not np.isfinite(v) else f"{v * scale:.9g}"


def point_row(p, true_tip=None, first: int = 1) -> list[str]:
    """The CSV row of MeasuredPoint ``p``; its number is ``p.index + first``."""
    tip = np.asarray(p.tip, float)
    true = np.full(3, np.nan) if true_tip is None else np.asarray(true_tip, float)
    err = tip - true
    cov = np.asarray(p.cov, float)
    sig = np.sqrt(np.clip(np.diag(cov), 0, None)) if np.all(np.isfinite(cov)) else np.full(3, np.nan)
    row = [str(p.index + first), _f(p.t)]
    row += [_f(v, 1e3) for v in tip] + [_f(v, 1e3) for v in true] + [_f(v, 1e6) for v in err]
    row += [_f(v, 1e6) for v in sig]
    row += [_f(cov[i, j], 1e12) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))]
    row += [_f(v, 1e3) for v in p.nominal] + [_f(v) for v in p.direction]
    row += [_f(v, 1e3) for v in p.z_reported] + [_f(v, 1e3) for v in p.laser] + [str(p.n_samples)]
    row += [_f(v, 1e3) for v in p.tip_chain] + [_f(p.t_start), str(p.moves), str(p.touches), p.estimator]
    row += [_f(v, 1e3) for v in p.z_carriage]
    return row


def positioning_row(e, true_tip=None, first: int = 1) -> list[str]:
    true = np.full(3, np.nan) if true_tip is None else np.asarray(true_tip, float)
    err = np.linalg.norm(true - e.target)
    berr = np.linalg.norm(np.asarray(e.believed) - e.target)
    row = [str(e.index + first), _f(e.t)] + [_f(v, 1e3) for v in e.target] + [_f(v, 1e3) for v in e.believed]
    row += [_f(v, 1e3) for v in true] + [_f(err, 1e6), _f(berr, 1e6), str(e.iterations), _f(e.duration),
                                         e.strategy]
    return row


class _Appender:
    """One CSV file, each row flushed and fsync'ed as it is appended."""

    def __init__(self, path: Path, columns):
        self.path = Path(path)
        self.columns = list(columns)
        self.rows = 0  # rows appended by this run

    def start(self, keep: bool) -> None:
        """Create the file with its header (replacing one), or keep an existing one (``keep``)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rows = 0
        if keep and self.path.exists():
            return
        with self.path.open("w", newline="") as f:
            csv.writer(f).writerow(self.columns)
            f.flush()
            os.fsync(f.fileno())

    def append(self, row):
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow(row)
            f.flush()
            os.fsync(f.fileno())
        self.rows += 1


def journal_bounds(path) -> tuple[int, int] | None:
    """(fewest, most) rows points.csv may hold by the journal at ``path`` (module docstring);
    None without a journal."""
    path = Path(path)
    if not path.exists():
        return None
    last = None
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0] in ("begin", "end") and parts[1].isdigit():
            last = (parts[0], int(parts[1]))
    if last is None:
        return None
    return (last[1], last[1]) if last[0] == "end" else (last[1] - 1, last[1])


class PointLogger(LeafSystem):
    def __init__(self, path, rate: float = 200.0, positioning_path=None, resume: bool = False, first_point: int = 1):
        super().__init__()
        self.resume = bool(resume)
        self.first_point = int(first_point)  # the number of the run's first point (a resumed run: after those on disk)
        self._points = _Appender(path, POINT_COLUMNS)
        self._pos = _Appender(positioning_path, POSITIONING_COLUMNS) if positioning_path else None
        self.rows: list[list[str]] = []  # what was written (for the job's report)
        self.positioning_rows: list[list[str]] = []
        self.true_tips: list[np.ndarray] = []
        self.journal: Path | None = None  # set_journal
        self._in_points = self.DeclareAbstractInputPort("points", Value(Records()))
        self._in_pos = self.DeclareAbstractInputPort("positionings", Value(Records()))
        self._in_true = self.DeclareVectorInputPort("true_tip", 3)
        self.DeclareInitializationPublishEvent(self._start)
        self.DeclarePeriodicPublishEvent(1.0 / float(rate), 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    @property
    def path(self) -> Path:
        return self._points.path

    def set_journal(self, path) -> None:
        """Keep the write-ahead journal of the points file at ``path`` (module docstring). No I/O here."""
        self.journal = Path(path)

    def _note(self, word: str, n: int) -> None:
        with self.journal.open("a") as f:
            f.write(f"{word} {n}\n")
            f.flush()
            os.fsync(f.fileno())

    def _start(self, context):
        for f in (self._points, self._pos):
            if f is not None:
                f.start(keep=self.resume)
        self.rows.clear()
        self.positioning_rows.clear()
        self.true_tips.clear()
        return EventStatus.Succeeded()

    def _true(self, context):
        if self._in_true.HasValue(context):
            return np.array(self._in_true.Eval(context), float)
        return None

    def _publish(self, context):
        pts = self._in_points.Eval(context)
        if len(pts) > self._points.rows:
            true = self._true(context)
            for p in pts[self._points.rows:]:
                row = point_row(p, true, self.first_point)
                n = int(row[0])  # the point's number in the file
                if self.journal is not None:
                    self._note("begin", n)
                self._points.append(row)
                if self.journal is not None:
                    self._note("end", n)
                self.rows.append(row)
                self.true_tips.append(np.full(3, np.nan) if true is None else true.copy())
        if self._pos is not None and self._in_pos.HasValue(context):
            evs = self._in_pos.Eval(context)
            if len(evs) > self._pos.rows:
                true = self._true(context)
                for e in evs[self._pos.rows:]:
                    row = positioning_row(e, true, self.first_point)
                    self._pos.append(row)
                    self.positioning_rows.append(row)
        return EventStatus.Succeeded()
