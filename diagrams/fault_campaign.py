"""Fault campaign: short measurement jobs through the sim-backed emulators, each with one random fault.

``run_campaign(runs, out, seed=...)`` runs ``runs`` short sphere jobs (``job.n_points``
points, kinematic plant) through emulators backed by the simulated machine
(``hw_interface/sim_backends.py``), each in a fresh emulator set whose stages were homed
earlier in this power cycle, with one fault drawn from ``KINDS`` at a random time in the
run (``draw_fault``; the fault spec of ``hw_interface/emulation.py``):

=================  ==========================================================================
kind               what happens at time t (s of wall time after the job starts)
=================  ==========================================================================
mute               a stage (``zaberK``) or a laser (``laserK``) stops answering / streaming
stall              a stage's next moves stall (stop, status 13) after 0.05-1 mm
corrupt            outgoing Zaber or laser bytes XOR-ed with probability 0.2-3 %
lost_bytes         outgoing Zaber or laser bytes dropped with probability 0.2-3 %
laser_code         a laser reports an error value (no object, too close, too far, ...)
probe_stuck        the probe line stays triggered
probe_spurious     the probe triggers for 5-50 ms with nothing touched
emulator_killed    the Zaber, laser or probe emulator dies (its ports close)
client_killed      the measuring process (``microcmm measure`` in a subprocess) is killed (SIGKILL)
=================  ==========================================================================

Each run is then checked (``RunOutcome``):

* it ends in DONE or FAULT (a killed client: KILLED), never anything else;
* DONE or FAULT: the motors confirmed stopped, or the stages that did not confirm named in
  report.txt ("NOT confirmed for stage(s) ..."); KILLED: the emulated stages at rest within
  5 s of the kill (nobody is left to stop them: a real machine's last Move ends by itself);
* the points on disk equal the points the run logged (the points before the run plus the
  controller's points of this run; every row complete: ``diagrams.run_folder.point_rows``);
  a killed client cannot say: its write-ahead journal (``points.journal``,
  ``systems/point_logger.py``) does, exactly unless the kill fell between a row's begin and
  end records (then N - 1 or N rows);
* not DONE: the faults are cleared (a killed emulator restarted on the same simulated
  machine), and ``--resume`` (``run_hardware_job(..., resume=True)``) completes the job:
  DONE with points 1..n on disk, the first run's rows unchanged. A resume that faults in
  turn (on a loaded machine a device can miss its 0.2 s reply deadline) is resumed again,
  at most ``RESUME_ATTEMPTS`` times in all; the attempts and their faults are recorded.
  A run that faulted mid-touch leaves the stylus on the part: the resume's pre-flight
  backs it off along the surface normal (``HardwareSession.preflight``).

``outcome_table(outcomes)`` is the table of kind x outcome with the resume successes;
``write_campaign`` writes ``campaign.json`` (every run: its fault, outcome, checks) and
``campaign.txt`` (the table). The command: ``microcmm campaign faults --runs 100 --out DIR``
(``diagrams/cli/campaign.py``).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

KINDS = ("mute", "stall", "corrupt", "lost_bytes", "laser_code", "probe_stuck", "probe_spurious",
         "emulator_killed", "client_killed")
RESUME_ATTEMPTS = 3  # a resume can meet a fault of its own (a loaded machine): it is resumed in turn
LASER_CODES = (16370, 16372, 16374, 16376, 16378)  # optoNCDT error values (hw_interface/optoncdt/protocol.py)


@dataclass
class FaultPlan:
    kind: str
    t: float  # s after the job starts (wall time)
    spec: str = ""  # fault spec to inject (hw_interface/emulation.py), "" for kill actions
    target: str = ""  # emulator killed ("zaber" | "lasers" | "probe"), or "client"

    def describe(self) -> str:
        what = self.spec or f"kill {self.target}"
        return f"{self.kind} at {self.t:.2f} s: {what}"


def draw_fault(rng: np.random.Generator, t_max: float) -> FaultPlan:
    """One fault: a kind from ``KINDS`` and a time uniform in [0.3 s, t_max]; its parameters drawn too."""
    kind = str(rng.choice(KINDS))
    t = float(rng.uniform(0.3, max(0.4, t_max)))
    k = int(rng.integers(1, 4))
    seed = int(rng.integers(1, 10**6))
    dev = "zaber" if rng.random() < 0.5 else "laser"
    if kind == "mute":
        return FaultPlan(kind, t, f"{dev}{k}:mute")
    if kind == "stall":
        return FaultPlan(kind, t, f"zaber{k}:stall_after_mm={rng.uniform(0.05, 1.0):.2f}")
    if kind in ("corrupt", "lost_bytes"):
        key = "corrupt" if kind == "corrupt" else "drop"
        return FaultPlan(kind, t, f"{dev}:{key}={rng.uniform(0.002, 0.03):.4f},seed={seed}")
    if kind == "laser_code":
        return FaultPlan(kind, t, f"laser{k}:no_target,error_code={int(rng.choice(LASER_CODES))}")
    if kind == "probe_stuck":
        return FaultPlan(kind, t, "probe:stuck")
    if kind == "probe_spurious":
        return FaultPlan(kind, t, f"probe:spurious_at=0,spurious_ms={rng.uniform(5, 50):.0f}")
    if kind == "emulator_killed":
        return FaultPlan(kind, t, "", str(rng.choice(("zaber", "lasers", "probe"))))
    return FaultPlan(kind, t, "", "client")


@dataclass
class RunOutcome:
    index: int
    fault: dict
    outcome: str  # DONE | FAULT | KILLED | ERROR (an exception in the campaign itself)
    fault_text: str = ""
    motors_ok: bool = False  # confirmed stopped, or the unconfirmed stages named
    unconfirmed: list = field(default_factory=list)
    points_ok: bool = False  # points on disk == points logged, every row complete
    points_on_disk: int = 0
    points_logged: int = -1
    resume: str = "not needed"  # "not needed" | "DONE" | what went wrong
    resume_points: int = 0
    resume_attempts: int = 0
    resume_faults: list = field(default_factory=list)  # faults of resumes that did not complete
    wall_s: float = 0.0
    error: str = ""

    @property
    def passed(self) -> bool:
        return (self.outcome in ("DONE", "FAULT", "KILLED") and self.motors_ok and self.points_ok
                and self.resume in ("not needed", "DONE"))


def _short_scenario(n_points: int, seed: int, extra=()):
    from diagrams.scenario import load_scenario

    return load_scenario(overrides=["plant=kinematic", f"job.n_points={n_points}", f"random_seed={seed}", *extra])


def _overrides(n_points: int, seed: int, extra=()) -> list[str]:
    return ["plant=kinematic", f"job.n_points={n_points}", f"random_seed={seed}", *extra]


def _rows(out: Path):
    from diagrams import run_folder as RF

    try:
        return RF.point_rows(out / "points.csv"), ""
    except ValueError as e:
        return None, str(e)


def _stages_at_rest(emu, scenario) -> bool:
    """The stages come to rest after the client was killed. Nobody is left to send Stop, so each stage
    finishes the absolute move it was sent last (streamed touch steps end within a tick): at most the
    whole travel at the stages' top speed, plus 1 s. (A 5 s bound failed a kill during a long transit.)"""
    from analysis.machine import load_machine

    st = load_machine(scenario.machine).stage
    t_end = time.monotonic() + (st.z_max - st.z_min) / st.max_speed + 1.0
    while time.monotonic() < t_end:
        if not any(emu.truth.stage_backend.is_moving(i) for i in range(3)):
            return True
        time.sleep(0.05)
    return False


def _act(emu, plan: FaultPlan, proc_box: dict) -> None:
    if plan.spec:
        emu.inject(plan.spec)
    elif plan.target == "client":
        p = proc_box.get("proc")
        if p is not None and p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
            proc_box["killed"] = True
    else:
        emu.kill(plan.target)


def journal_bounds(path):
    from systems.point_logger import journal_bounds as jb

    return jb(path)


def _client_run(sc_overrides, out: Path, urls: dict, plan: FaultPlan, emu, proc_box: dict):
    """``microcmm measure`` in a subprocess against the emulators; SIGKILL at plan.t."""
    cmd = [sys.executable, "-m", "diagrams.cli", "measure", "--hardware", "--quiet", "--out", str(out),
           "--motors", urls["motors"], "--lasers", urls["laser_a"], urls["laser_b"], urls["laser_c"],
           "--probe", urls["probe"]]
    for o in sc_overrides:
        cmd += ["--set", o]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    proc_box["proc"] = proc
    # the job starts once the subprocess has imported and opened the devices: count t from its first point file
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60 and proc.poll() is None and not (out / "manifest.json").exists():
        time.sleep(0.02)
    timer = threading.Timer(plan.t, _act, (emu, plan, proc_box))
    timer.start()
    try:
        _, err = proc.communicate(timeout=600)
    finally:
        timer.cancel()
    return proc.returncode, err


def run_one(index: int, plan: FaultPlan, out: Path, *, n_points: int = 2, seed: int = 1, extra=()) -> RunOutcome:
    """One run of the campaign (module docstring): the faulty run, its checks, the resume."""
    from diagrams.hardware_job import run_hardware_job
    from hw_interface.sim_backends import start_emulators

    out = Path(out)
    res_o = RunOutcome(index, asdict(plan), "ERROR")
    t_start = time.monotonic()
    sc = _short_scenario(n_points, seed, extra)
    # Homed earlier in this power cycle: homing through the job's --home path moves each stage from the
    # scenario's initial height to its home sensor and back (about 2 x 150 mm at 4 mm/s, over a minute
    # per run), longer than the short job the campaign is about; tests/test_hw_preflight.py homes so.
    emu = start_emulators(sc, backed_by_sim=True, homed=True)
    try:
        proc_box: dict = {}
        if plan.kind == "client_killed":
            rc, err = _client_run(_overrides(n_points, seed, extra), out, dict(emu.urls), plan, emu, proc_box)
            rows, why = _rows(out)
            if proc_box.get("killed"):
                res_o.outcome = "KILLED"
                res_o.fault_text = "the client was killed (SIGKILL)"
                res_o.motors_ok = _stages_at_rest(emu, sc)
                # the client's write-ahead journal of points.csv says what the file must hold: exactly
                # N rows after "end N"; N - 1 or N after "begin N" (killed between the two: unknown)
                bounds = journal_bounds(out / "points.journal")
                lo, hi = bounds if bounds is not None else (0, 0)
                res_o.points_logged = lo if lo == hi else -1
                res_o.points_ok = rows is not None and lo <= len(rows) <= hi
                res_o.error = why or ("" if res_o.points_ok else
                                      f"points on disk {len(rows) if rows is not None else '?'}, the journal says "
                                      f"{lo}" + (f"..{hi}" if hi != lo else ""))
            else:  # the job ended before the kill: its own report tells
                rep = json.loads((out / "report.json").read_text()) if (out / "report.json").exists() else {}
                result = rep.get("result", "")
                res_o.outcome = ("DONE" if result == "done" else "FAULT" if result == "fault" else
                                 f"OTHER ({result or 'no report; exit ' + str(rc)})")
                _check_report(res_o, rep, out, rows, why)
        else:
            timer = threading.Timer(plan.t, _act, (emu, plan, proc_box))
            timer.start()
            try:
                res = run_hardware_job(sc, out, urls=dict(emu.urls), truth=emu.truth)
            finally:
                timer.cancel()
            rows, why = _rows(out)
            res_o.outcome = "DONE" if res.ok else "FAULT" if res.mode == "FAULT" else f"OTHER ({res.mode})"
            _check_report(res_o, res.report, out, rows, why, fault=res.fault)
        res_o.points_on_disk = len(rows) if rows is not None else -1
        # resume: faults cleared, a killed emulator restarted on the same machine
        if res_o.outcome != "DONE":
            time.sleep(0.2)
            emu.clear_faults()
            if plan.kind == "emulator_killed":
                emu.restart(plan.target)
            first = rows or []
            for attempt in range(1, RESUME_ATTEMPTS + 1):  # each resume continues from the points on disk
                res2 = run_hardware_job(sc, out, urls=dict(emu.urls), truth=emu.truth, resume=True)
                res_o.resume_attempts = attempt
                if res2.ok:
                    break
                res_o.resume_faults.append(res2.fault)
                emu.clear_faults()
            rows2, why2 = _rows(out)
            nums = [int(r["point"]) for r in rows2] if rows2 is not None else []
            res_o.resume_points = len(nums)
            if not res2.ok:
                res_o.resume = f"{res2.mode}: {res2.fault}"
            elif nums != list(range(1, res2.n_targets + 1)):
                res_o.resume = f"points on disk {nums} after the resume, planned 1..{res2.n_targets}"
            elif rows2[:len(first)] != first:
                res_o.resume = "the resume changed the rows measured before it"
            else:
                res_o.resume = "DONE"
    except Exception as e:  # the campaign records it and goes on
        res_o.error = f"{type(e).__name__}: {e}"
    finally:
        emu.stop()
    res_o.wall_s = time.monotonic() - t_start
    return res_o


def _check_report(o: RunOutcome, rep: dict, out: Path, rows, why: str, fault: str | None = None) -> None:
    hw = rep.get("hardware", {}) if rep else {}
    o.fault_text = fault if fault is not None else rep.get("fault", "")
    o.unconfirmed = list(hw.get("stages_unconfirmed", []))
    txt = (out / "report.txt").read_text() if (out / "report.txt").exists() else ""
    stopped = bool((rep or {}).get("motors_stopped", False))
    named = bool(o.unconfirmed) and f"NOT confirmed for stage(s) {', '.join(o.unconfirmed)}" in txt
    o.motors_ok = (not o.unconfirmed and stopped) or named
    before = int(hw.get("points_before_this_run", 0) or 0)
    o.points_logged = before + int(hw.get("points_recorded_this_run", 0) or 0)
    o.points_ok = rows is not None and len(rows) == o.points_logged
    if why:
        o.error = why


def outcome_table(outcomes) -> str:
    """Kind x outcome (DONE / FAULT / KILLED / other), resumes completed, runs passing every check."""
    cols = ("DONE", "FAULT", "KILLED", "other")
    lines = [f"{'kind':16s} {'runs':>4s} " + " ".join(f"{c:>6s}" for c in cols)
             + f" {'resumed':>8s} {'passed':>7s}"]
    tot = {c: 0 for c in (*cols, "runs", "resumed", "needed", "passed")}
    for kind in KINDS:
        os_ = [o for o in outcomes if o.fault["kind"] == kind]
        if not os_:
            continue
        n = {c: sum(1 for o in os_ if (o.outcome if o.outcome in cols[:3] else "other") == c) for c in cols}
        need = [o for o in os_ if o.outcome != "DONE"]
        res = sum(1 for o in need if o.resume == "DONE")
        ok = sum(1 for o in os_ if o.passed)
        lines.append(f"{kind:16s} {len(os_):4d} " + " ".join(f"{n[c]:6d}" for c in cols)
                     + f" {f'{res}/{len(need)}':>8s} {f'{ok}/{len(os_)}':>7s}")
        for c in cols:
            tot[c] += n[c]
        tot["runs"] += len(os_)
        tot["resumed"] += res
        tot["needed"] += len(need)
        tot["passed"] += ok
    lines.append(f"{'all':16s} {tot['runs']:4d} " + " ".join(f"{tot[c]:6d}" for c in cols)
                 + f" {str(tot['resumed']) + '/' + str(tot['needed']):>8s} "
                 f"{str(tot['passed']) + '/' + str(tot['runs']):>7s}")
    return "\n".join(lines)


def write_campaign(out: Path, outcomes, meta: dict) -> None:
    from diagrams.run_folder import write_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {**meta, "runs": [{**asdict(o), "passed": o.passed} for o in outcomes]}
    write_atomic(out / "campaign.json", json.dumps(doc, indent=1, default=str))
    failed = [o for o in outcomes if not o.passed]
    text = [f"fault campaign: {len(outcomes)} runs, {meta.get('n_points')} points each, seed {meta.get('seed')}",
            "", outcome_table(outcomes), ""]
    if failed:
        text.append("runs failing a check:")
        for o in failed:
            text.append(f"  run {o.index} ({FaultPlan(**o.fault).describe()}): outcome {o.outcome}, motors "
                        f"{'ok' if o.motors_ok else 'NOT ok'}, points {o.points_on_disk} on disk / {o.points_logged} "
                        f"logged, resume {o.resume}{'; ' + o.error if o.error else ''}")
    write_atomic(out / "campaign.txt", "\n".join(text) + "\n")


def run_campaign(runs: int, out, *, seed: int = 1, n_points: int = 2, t_max: float | None = None,
                 kinds=None, progress=None, overrides=()) -> list[RunOutcome]:
    """``runs`` runs (module docstring) into ``out``/run_NNN; faults drawn with ``seed``. ``t_max``: the
    latest fault time [s] (default: the duration of a fault-free run, measured first as run 0);
    ``kinds``: restrict the draw to these kinds (in turn, when given); ``overrides``: more scenario
    ``key=value`` overrides for every job (e.g. faster probing). Writes campaign.json/.txt
    after every run (a campaign cut short keeps what it has)."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    unknown = [k for k in (kinds or ()) if k not in KINDS]
    if unknown:
        raise ValueError(f"unknown fault kind(s) {unknown} (known: {', '.join(KINDS)})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    overrides = tuple(overrides)
    meta = {"seed": seed, "n_points": n_points, "runs_planned": runs, "overrides": list(overrides)}
    if t_max is None:  # a fault-free run sets the time scale of the faults
        from diagrams.hardware_job import run_hardware_job
        from hw_interface.sim_backends import start_emulators

        sc = _short_scenario(n_points, seed, overrides)
        t0 = time.monotonic()
        with start_emulators(sc, backed_by_sim=True, homed=True) as emu:  # homed earlier (see run_one)
            base = run_hardware_job(sc, out / "baseline", urls=dict(emu.urls), truth=emu.truth)
        t_max = max(1.0, 0.9 * (time.monotonic() - t0))
        meta["baseline"] = {"mode": base.mode, "fault": base.fault, "wall_s": time.monotonic() - t0}
    meta["t_max_s"] = t_max
    outcomes: list[RunOutcome] = []
    for i in range(1, runs + 1):
        plan = draw_fault(rng, t_max)
        if kinds:
            kind = kinds[(i - 1) % len(kinds)]
            while plan.kind != kind:
                plan = draw_fault(rng, t_max)
        o = run_one(i, plan, out / f"run_{i:03d}", n_points=n_points, seed=seed, extra=overrides)
        outcomes.append(o)
        write_campaign(out, outcomes, meta)
        if progress is not None:
            progress(o)
    return outcomes
