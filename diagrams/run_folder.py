"""A run's folder: measured points are never overwritten, and a resume continues only the same run.

* ``fresh_folder(out, refuse)``: a folder holding measured points (points.csv
  with rows) is never reused by a new run: with ``refuse`` that is a ValueError
  naming the folder and ``--resume``; otherwise the run goes to the first free
  ``<out>.2``, ``<out>.3``, ... (the caller says which).
* ``write_manifest`` / ``check_manifest``: ``manifest.json`` says what the points
  belong to (what was planned, on which machine, ``scenario_hash``: the whole
  scenario but its device URLs and viewer) and with which software
  (``versions``: microcmm, drake, numpy); a resume whose manifest differs in any
  field is refused with the field, a different software version only warned about.
* ``point_rows(path)``: the rows of a points.csv, each checked complete (every
  column of the header, the file ending in a newline) and numeric (a truncated
  last write is refused, naming the row), numbered 1..n.
Files are written to a temporary name, fsync'ed and renamed.
"""
from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

POINT_FIELDS = ("x_mm", "y_mm", "z_mm", "cov_xx_um2", "cov_xy_um2", "cov_xz_um2", "cov_yy_um2", "cov_yz_um2",
                "cov_zz_um2")


def write_atomic(path: Path, text: str) -> None:
    """``text`` to ``path`` through a temporary file, fsync'ed, then renamed over it."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def measured_points(out: Path) -> int:
    """Number of data rows in ``out``/points.csv (0 if there is none)."""
    p = Path(out) / "points.csv"
    if not p.exists():
        return 0
    with p.open(newline="", encoding="utf-8-sig") as f:
        return max(sum(1 for _ in f) - 1, 0)


def fresh_folder(out, refuse: bool) -> tuple[Path, str]:
    """(folder to write, note): ``out`` itself unless it holds measured points (see the module docstring)."""
    out = Path(out)
    n = measured_points(out)
    if n == 0:
        return out, ""
    if refuse:
        raise ValueError(f"{out} holds {n} measured points: give --resume to continue that run, or another "
                         f"--out (measured points are never overwritten)")
    k = 2
    while measured_points(out.with_name(f"{out.name}.{k}")) or (out.with_name(f"{out.name}.{k}") / "report.json").exists():
        k += 1
    new = out.with_name(f"{out.name}.{k}")
    return new, f"{out} holds {n} measured points (kept): this run writes to {new}"


# Scenario fields that do not change what the points mean: the device URLs (a re-plugged adapter gets
# another port) and the viewer.
HASH_EXCLUDED = ("hardware", "meshcat")
WARN_ONLY = ("versions",)  # manifest fields whose change is warned about on resume, not refused


def scenario_hash(scenario, exclude=HASH_EXCLUDED) -> str:
    """SHA-256 (first 16 hex digits) of the scenario's fields but ``exclude``, as sorted JSON."""
    import dataclasses
    import hashlib

    d = {k: v for k, v in dataclasses.asdict(scenario).items() if k not in exclude}
    text = json.dumps(d, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def software_versions() -> dict:
    """The versions of microcmm, drake and numpy installed ("unknown" where metadata is missing)."""
    import importlib.metadata as M

    out = {}
    for name in ("microcmm", "drake", "numpy"):
        try:
            out[name] = M.version(name)
        except M.PackageNotFoundError:
            out[name] = "unknown"
    return out


def write_manifest(out: Path, manifest: dict) -> None:
    write_atomic(Path(out) / "manifest.json", json.dumps(manifest, indent=2))


def check_manifest(out: Path, manifest: dict) -> list[str]:
    """Refuse a resume in ``out`` unless its manifest.json matches ``manifest`` field by field
    (a ValueError naming the field); returns warnings for the ``WARN_ONLY`` fields that differ."""
    path = Path(out) / "manifest.json"
    if not path.exists():
        raise ValueError(f"cannot resume: {path} is missing, so nothing says what the points on disk belong to")
    old = json.loads(path.read_text())
    warnings = []
    for key, value in manifest.items():
        if old.get(key) == value:
            continue
        if key in WARN_ONLY:
            warnings.append(f"{key} changed since the points were measured ({old.get(key)} -> {value}): the "
                            f"resumed points are measured by other software")
            continue
        if key == "scenario_hash":
            raise ValueError(f"cannot resume in {out}: the scenario changed since the points were measured "
                             f"(scenario_hash {old.get(key)} -> {value}; every field counts but the device URLs "
                             f"and meshcat): resume with the scenario and --set options of the first run")
        raise ValueError(f"cannot resume in {out}: {key} changed since the points were measured "
                         f"({str(old.get(key))[:60]} -> {str(value)[:60]})")
    return warnings


def point_rows(path) -> list[dict]:
    """The rows of a points.csv, validated (see the module docstring); [] if there is no file."""
    path = Path(path)
    if not path.exists():
        return []
    with path.open(newline="", encoding="utf-8-sig") as f:
        text = f.read()
    rows = list(csv.DictReader(text.splitlines(keepends=True)))
    if text and not text.endswith("\n"):
        # a write cut before its newline: the next append would join onto this line
        raise ValueError(f"cannot resume: {path} row {len(rows)} is incomplete: the file does not end in a newline "
                         f"(a truncated write?); remove the cut row to resume")
    for n, r in enumerate(rows, start=1):
        if None in r or any(v is None for v in r.values()):
            have = len(r) - (None in r) - sum(v is None for v in r.values()) + len(r.get(None) or ())
            raise ValueError(f"cannot resume: {path} row {n} is incomplete: {have} fields, the header has "
                             f"{len(r) - (None in r)} (a truncated write?)")
        if r.get("point") != str(n):
            raise ValueError(f"cannot resume: {path} row {n} is point {r.get('point')!r}, expected {n}")
        try:
            v = [float(r[k]) for k in POINT_FIELDS]
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"cannot resume: {path} row {n} is incomplete or not numeric (a truncated write?): "
                             f"{dict(list(r.items())[:6])}") from None
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"cannot resume: {path} row {n} has a non-finite coordinate or covariance")
    return rows
