"""Replaying the NIST I++ DME test suite against the server, and a line client over TCP.

The NIST I++ DME Test Suite 3.0 ships, per command, a ``.prg`` file of client
lines and, for some, a ``.res`` file of the server's expected replies; the
copies the project uses are in ``tests/data/nist_ippdme/`` (README there).
``replay_nist(address)`` sends each ``.prg`` session to a running server and
compares the replies' *structure* with the ``.res`` transcript: per tag, the
order of ``&``, ``#``, ``!`` and ``%``, and the names of each ``#`` reply's data
items (``X,Y,Z``, ``ErrStatus``; not their values, which depend on the machine;
a run of equal ``#`` entries counted once, as a list's length does). ``selftest()`` (``microcmm serve --selftest``)
starts an in-process server on the twin (kinematic plant, ideal components, as
fast as possible, a free loopback port), replays every session, prints a table
and returns the exit code (0 when each session matches or differs exactly as
``NIST_DIFFERENT`` lists, with its reason; 1 otherwise). ``tests/test_ippdme.py``
calls the same functions.

``Client`` is a line client with a reader thread (``send``, ``wait``,
``transaction``); ``open_session`` retries the first line while the previous
client's session is still ending.
"""
from __future__ import annotations

import re
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

# tests/data/nist_ippdme/ of the repository (this file is diagrams/ippdme/replay.py)
NIST_DIR = Path(__file__).resolve().parents[2] / "tests" / "data" / "nist_ippdme"

# NIST programs whose replies do not depend on the NIST simulator's machine and world:
# the same tags with the same & / # / ! / % sequence and the same data items in each #.
NIST_SAME_STRUCTURE = ("DisableUser", "EnableUser", "EndSession", "EnumTools", "GetChangeToolAction", "GetDMEVersion",
                       "GetErrStatusE", "GetErrorInfo", "GetMachineClass", "GetXtdErrStatus", "GoTo_Test", "Home",
                       "Home_Test", "IsHomed", "IsUserEnabled", "StartSession", "StopDaemon")

_ROTARY = "rotary table commands (0501): a 3-axis parallel machine has none"
_HEAD = "R() / Tool.A/B/C axes (0506): no rotary table, no articulated head; the rest follows in the error state (0514)"
_TOOL = "NIST's tool \"BaseTool\" (1502): our tools are Probe1, NoTool, RefTool; 0514 / 0508 follow"
_CSY = "MoveableMachineCsy / MultipleArmCsy / Jog / Sensor csys (0506): only MachineCsy and PartCsy; 0514 follows"
_LIMIT = "values beyond our machine's limits (GoToPar.Speed max 10.22 mm/s, Accel max 50 mm/s^2): clamped with the " \
         "warning 0504 (severity 1); NIST's simulator has other limits"
_SCAN = "scanning (0501): the TP8 is a touch-trigger probe"
_STYLUS = "AlignTool to a vector off +z (2002): the stylus is fixed vertical; 0514 follows"
# Sessions whose replies differ from the .res in structure, with the first differing tag and why. The test
# (tests/test_ippdme.py) asserts that exactly these differ, each first at this tag: a new difference fails.
NIST_DIFFERENT = {
    "AbortE": ("00005", "the .res answers the program's event tags E0005 / E0010 under 00005 / 00010 (the NIST "
                        "transcript does not match its own .prg); we answer under the tags sent"),
    "AbortE_TestWhileMoving": ("E0060", "its GoTo(X(20), Y(40), Z(60)) is outside our envelope (+-50 mm about the "
                                        "centre): 1008, no motion, so no OnMoveReportE data from E0060"),
    "AlignPart": ("00010", _ROTARY), "CenterPart": ("00010", _ROTARY), "TiltPart": ("00010", _ROTARY),
    "TiltCenterPart": ("00010", _ROTARY),
    "AlignTool": ("00010", _STYLUS), "allResOK": ("00101", _STYLUS + "; then rotary, CollisionVolume, scanning"),
    "ChangeTool": ("00010", _TOOL), "FindTool": ("00010", _TOOL), "SetTool": ("00010", _TOOL),
    "EnumAllProp": ("00005", _TOOL),
    "EnumProp": ("00005", _TOOL + "; and the .res stops after tag 00030 (no replies for the rest)"),
    "ClearAllErrors": ("00005", "the .res answers the program's event tag E0005 under 00005 (as AbortE)"),
    "DCXpart": ("E0001", _HEAD), "Get": ("00010", _HEAD), "GoTo": ("00090", _HEAD),
    "OnMoveReportE": ("E0010", _HEAD), "OnPtMeasReport": ("00010", _HEAD),
    "GetCoordSystem": ("00015", _CSY), "SetCoordSystem": ("00015", _CSY), "SetCsyTransformation": ("00056", _CSY),
    "GetCsyTransformation": ("00010", _CSY),
    "GetProp": ("00090", "Tool.CollisionVolume (0506): the executor keeps the stylus clear itself"),
    "GetPropE": ("E0090", "Tool.CollisionVolume (0506): the executor keeps the stylus clear itself"),
    "LockAxis": ("00010", "LockAxis (0501): the parallel kinematics cannot lock a Cartesian axis"),
    "ReQualify": ("00010", "ReQualify (0501): qualification is microcmm simulate --qualify"),
    "OnScanReport": ("00010", _SCAN), "ScanInCylEndIsPlane": ("00010", _SCAN), "ScanInCylEndIsSphere": ("00010", _SCAN),
    "ScanInPlaneEndIsCyl": ("00010", _SCAN), "ScanInPlaneEndIsPlane": ("00010", _SCAN),
    "ScanInPlaneEndIsSphere": ("00010", _SCAN), "ScanOnCircle": ("00010", _SCAN), "ScanOnCircleHint": ("00010", _SCAN),
    "ScanOnLine": ("00010", _SCAN), "ScanOnLineHint": ("00010", _SCAN), "ScanUnknownHint": ("00010", _SCAN),
    "PtMeas": ("00040", _LIMIT + "; then PtMeas at NIST coordinates with no surface there (1006, retracted), "
                        "0514 after it"),
    "SetProp": ("00010", _LIMIT), "numbersCmdOK": ("00020", _LIMIT + "; Speed 0.5 is inside ours (NIST: 0504)"),
    "StopAllDaemons": ("00010", "StopAllDaemons with none active: the spec's warning 0512 (severity 1)"),
    "allCmdOK": ("00030", "every kind above: rotary table, fixed stylus, BaseTool, R() / Tool.A, other csys, "
                          "CollisionVolume, scanning"),
}
NIST_ALL = tuple(sorted(NIST_SAME_STRUCTURE + tuple(NIST_DIFFERENT)))


def first_tag(detail: str) -> str:
    """The tag a ``ReplayResult.detail`` names first ("tag 00010: ..." -> "00010"), or ""."""
    return detail.split()[1].rstrip(":") if detail.startswith("tag ") else ""


def prg_lines(text: str) -> list[str]:
    """The lines of a NIST ``.prg`` / ``.res`` file (its ``\\\\`` separators and ``:`` end marks dropped)."""
    return [ln.strip() for ln in text.splitlines() if ln.strip() and ln.strip() not in ("\\\\", ":")]


_ITEM = re.compile(r"([A-Za-z][\w.]*)\s*\(")


def data_items(data: str) -> str:
    """The names of the top-level data items of a ``#`` reply's data, e.g. ``X,Y,Z`` for
    ``X(1.0), Y(2.0), Z(3.0)``; "" for a bare string or number."""
    names, depth, quoted, start = [], 0, False, 0
    for i, ch in enumerate(data):
        if ch == '"':
            quoted = not quoted
        elif quoted:
            continue
        elif ch == "(":
            if depth == 0:
                m = _ITEM.search(data, start, i + 1)
                if m is not None and m.end() == i + 1:
                    names.append(m.group(1))
            depth += 1
        elif ch == ")":
            depth -= 1
        elif ch == "," and depth == 0:
            start = i + 1
    return ",".join(names)


def structure(lines) -> dict:
    """Per tag, the sequence of reply kinds (& # ! %), each ``#`` with the names of its data items
    (``#X,Y,Z``); a run of equal ``#`` entries counted once (a list's length depends on the machine)."""
    out: dict[str, list[str]] = {}
    for ln in lines:
        if len(ln) < 7:
            continue
        seq = out.setdefault(ln[:5], [])
        kind = ln[6] + (data_items(ln[8:]) if ln[6] == "#" else "")
        if not (kind[0] == "#" and seq and seq[-1] == kind):
            seq.append(kind)
    return out


# --------------------------------------------------------------------------
# A line client
# --------------------------------------------------------------------------
class Client:
    """A line client with a reader thread: ``send`` lines, ``wait`` for replies (``lines``)."""

    def __init__(self, address, timeout: float = 5.0):
        self.sock = socket.create_connection(address, timeout=timeout)
        self.sock.settimeout(None)
        self.lines: list[str] = []
        self.closed = False
        self.bad_endings = 0  # replies not ended by CR LF
        self._cond = threading.Condition()
        self._t = threading.Thread(target=self._read, name="ippdme-test-client", daemon=True)
        self._t.start()

    def _read(self):
        f = self.sock.makefile("rb")
        try:
            for raw in f:
                with self._cond:
                    if not raw.endswith(b"\r\n"):
                        self.bad_endings += 1
                    self.lines.append(raw.decode("ascii", "replace").rstrip("\r\n"))
                    self._cond.notify_all()
        except (OSError, ValueError):  # closed under us
            pass
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def send(self, line: str):
        self.sock.sendall((line + "\r\n").encode("ascii"))

    def wait(self, pred, timeout: float = 60.0) -> list[str]:
        """Wait until ``pred(lines)``; TimeoutError (or ConnectionError when the server closed) naming the last lines."""
        end = time.monotonic() + timeout
        with self._cond:
            while not pred(self.lines):
                if self.closed:
                    raise ConnectionError(f"connection closed; got {self.lines[-20:]}")
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"timed out after {timeout} s; got {self.lines[-20:]}")
                self._cond.wait(left)
            return list(self.lines)

    def transaction(self, line: str, timeout: float = 60.0) -> list[str]:
        """Send ``line`` and return its replies (tag &, #, !, %) once its % has arrived."""
        tag = line[:5]
        with self._cond:
            n0 = len(self.lines)
        self.send(line)
        self.wait(lambda ls: f"{tag} %" in ls[n0:], timeout)
        return [ln for ln in self.lines[n0:] if ln.startswith(tag + " ")]

    def close(self):
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
        self._t.join(2.0)


def open_session(address, first_line: str, timeout: float = 10.0):
    """A client whose first transaction (``first_line``) was answered: retried while a previous
    session is still ending (the server then refuses with an E0000 line and closes)."""
    deadline = time.monotonic() + timeout
    while True:
        c = Client(address)
        tag = first_line[:5]
        c.send(first_line)
        try:
            ls = c.wait(lambda ls: f"{tag} %" in ls or any(x.startswith("E0000 ") for x in ls), 10.0)
        except ConnectionError:
            ls = list(c.lines)
        if f"{tag} %" in ls:
            return c, [x for x in ls if x.startswith(tag + " ")]
        c.close()
        if time.monotonic() > deadline:
            raise TimeoutError(f"no session on {address}: {ls}")
        time.sleep(0.1)


# --------------------------------------------------------------------------
# The replay
# --------------------------------------------------------------------------
@dataclass
class ReplayResult:
    name: str
    matched: bool
    n_lines: int = 0  # client lines sent
    n_replies: int = 0  # reply lines received
    expected: dict = field(default_factory=dict)  # structure of the .res
    got: dict = field(default_factory=dict)  # structure of our replies
    detail: str = ""  # what differs (first differing tag), or the failure

    def row(self) -> str:
        return f"{self.name:22s} {'matched' if self.matched else 'DIFFERENT':9s} {self.n_lines:5d} {self.n_replies:7d}  " \
               f"{self.detail}"


def _difference(expected: dict, got: dict) -> str:
    for tag in list(expected) + [t for t in got if t not in expected]:
        e, g = expected.get(tag), got.get(tag)
        if e != g:
            return f"tag {tag}: expected {' '.join(e) if e else '(none)'}, got {' '.join(g) if g else '(none)'}"
    return ""


def replay_session(address, name: str, data_dir=NIST_DIR, timeout: float = 60.0) -> ReplayResult:
    """Replay ``<name>.prg`` against the server at ``address``; compare with ``<name>.res``."""
    data_dir = Path(data_dir)
    prg = prg_lines((data_dir / f"{name}.prg").read_text())
    res = prg_lines((data_dir / f"{name}.res").read_text())
    expected = structure(res)
    try:
        c, _ = open_session(address, prg[0])
    except (OSError, TimeoutError) as e:
        return ReplayResult(name, False, 1, 0, expected, {}, f"no session: {e}")
    try:
        for ln in prg[1:]:
            c.transaction(ln, timeout)
        time.sleep(0.05)  # anything after the last % (there should be nothing)
        got = structure(c.lines)
        bad = c.bad_endings
        n = len(c.lines)
    except (TimeoutError, ConnectionError) as e:
        return ReplayResult(name, False, len(prg), len(c.lines), expected, structure(c.lines), str(e))
    finally:
        c.close()
    detail = _difference(expected, got)
    if bad:
        detail = (detail + "; " if detail else "") + f"{bad} replies without CR LF"
    return ReplayResult(name, not detail, len(prg), n, expected, got, detail)


def replay_nist(address, names=NIST_SAME_STRUCTURE, data_dir=NIST_DIR, timeout: float = 60.0) -> list[ReplayResult]:
    """Replay each named NIST session (``.prg`` with its ``.res``) against the server at ``address``."""
    data_dir = Path(data_dir)
    missing = [n for n in names if not (data_dir / f"{n}.prg").exists() or not (data_dir / f"{n}.res").exists()]
    if missing:
        raise FileNotFoundError(f"{data_dir}: no .prg/.res for {', '.join(missing)}")
    return [replay_session(address, n, data_dir, timeout) for n in names]


def all_programs_parse(data_dir=NIST_DIR) -> tuple[int, list[str]]:
    """(number of .prg files, the lines of them that do not parse, each with its file and error)."""
    from diagrams.ippdme import protocol as P

    files = sorted(Path(data_dir).glob("*.prg"))
    bad = []
    for path in files:
        for ln in prg_lines(path.read_text()):
            try:
                c = P.parse_line(ln)
                if c.name not in P.ALL_COMMANDS:
                    bad.append(f"{path.name}: {ln!r}: {c.name} is not an I++ DME command")
            except P.DmeError as e:
                bad.append(f"{path.name}: {ln!r}: {e.code:04d} {e.text}")
    return len(files), bad


def twin_server(scenario=None, plant: str = "kinematic"):
    """An in-process server on the twin: ideal components, as fast as possible, a free loopback port.

    Returns (server, machine); stop both (``server.stop(); machine.stop()``)."""
    from diagrams.ippdme.server import DmeServer
    from diagrams.live_machine import SimMachine
    from diagrams.scenario import load_scenario

    sc = scenario if scenario is not None else load_scenario(None, overrides=["components.ideal=true",
                                                                              f"plant={plant}"])
    m = SimMachine(sc, plant=plant, realtime=False).start()
    try:
        srv = DmeServer(m, host="127.0.0.1", port=0).start()
    except BaseException:
        m.stop()
        raise
    return srv, m


def selftest(data_dir=NIST_DIR, out=print, scenario=None) -> int:
    """``microcmm serve --selftest``: every NIST session with a .res in ``data_dir`` against an in-process
    server. Exit 0 when each one matches or differs exactly as ``NIST_DIFFERENT`` lists (its first differing
    tag), 1 otherwise (a new difference, or a listed one that changed)."""
    data_dir = Path(data_dir)
    n_files, bad = all_programs_parse(data_dir)
    names = sorted(p.stem for p in data_dir.glob("*.res") if (data_dir / f"{p.stem}.prg").exists())
    srv, m = twin_server(scenario)
    try:
        t0 = time.perf_counter()
        results = replay_nist(srv.address[:2], names=names, data_dir=data_dir)
        wall = time.perf_counter() - t0
    finally:
        srv.stop()
        m.stop()
    out(f"NIST I++ DME test suite sessions ({data_dir}) against the server (twin, kinematic plant, ideal components):")
    out(f"{'session':22s} {'result':9s} {'lines':>5s} {'replies':>7s}  difference")
    unexpected = []
    for r in results:
        out(r.row())
        listed = NIST_DIFFERENT.get(r.name)
        if r.matched and listed is None:
            continue
        if not r.matched and listed is not None and first_tag(r.detail) == listed[0]:
            out(f"{'':22s} listed: {listed[1]}")
            continue
        unexpected.append(r.name)
        out(f"{'':22s} UNEXPECTED: " + ("listed as differing at tag " + listed[0] if listed else "not listed"))
    n_ok = sum(r.matched for r in results)
    out(f"{n_ok} of {len(results)} sessions match their .res transcript in structure, "
        f"{len(results) - n_ok - len(unexpected)} differ as listed, {len(unexpected)} unexpected ({wall:.1f} s); "
        f"{n_files} .prg programs, {n_files and (n_files - len({b.split(':')[0] for b in bad}))} parse in full")
    for b in bad:
        out(f"  does not parse: {b}")
    return 0 if not unexpected and not bad else 1


# --------------------------------------------------------------------------
# A measuring client session
# --------------------------------------------------------------------------
def reply_values(data: str) -> dict:
    """``X(1.0), Y(2.0), Z(3.0), IJK(0, 0, 1)`` -> {"X": 1.0, "Y": 2.0, "Z": 3.0, "IJK": (0.0, 0.0, 1.0)}."""
    import re

    out = {}
    for name, args in re.findall(r"([A-Za-z]+)\(([^()]*)\)", data):
        vals = tuple(float(v) for v in args.split(",") if v.strip())
        out[name] = vals[0] if len(vals) == 1 else vals
    return out


def measure_points(client: Client, surface_mm, normals, first_tag: int = 100, timeout: float = 600.0,
                   home: bool = True):
    """Measure nominal surface points [mm, MachineCsy] with their outward normals by PtMeas over ``client``
    (a session already started): Probe1, OnPtMeasReport(X(), Y(), Z()), optionally Home first.

    Returns (N, 3) reported surface points [mm]; RuntimeError naming the point on an error reply."""
    import numpy as np

    tag = [first_tag]

    def tr(cmd: str):
        line = f"{tag[0]:05d} {cmd}"
        tag[0] += 1
        r = client.transaction(line, timeout)
        errs = [x for x in r if x[6:7] == "!"]
        if errs:
            raise RuntimeError(f"{line}: {errs[0]}")
        return [x[8:] for x in r if x[6:7] == "#"]

    tr('ChangeTool("Probe1")')
    tr("OnPtMeasReport(X(), Y(), Z())")
    if home:
        tr("Home()")
    out = []
    for p, n in zip(np.asarray(surface_mm, float), np.asarray(normals, float)):
        d = tr(f"PtMeas(X({p[0]:.6f}), Y({p[1]:.6f}), Z({p[2]:.6f}), IJK({n[0]:.9f}, {n[1]:.9f}, {n[2]:.9f}))")
        v = reply_values(d[0])
        out.append([v["X"], v["Y"], v["Z"]])
    return np.array(out, float).reshape(-1, 3)
