"""I++ DME 1.4 codec: client lines -> commands, replies -> lines, errors, Tool properties, frames.

Pure and testable on strings; no sockets, no Drake. Wire format (I++ DME 1.4,
cross-checked against the NIST I++ DME test suite's ``.prg`` / ``.res`` files):

* a client line is ``TTTTT Name(arguments)`` ended by CR LF: a 5-character tag,
  one space at position 6, the command. Command tags are ``00001`` .. ``99999``;
  event tags ``E0001`` .. ``E9999`` (event commands: their names end in ``E``,
  ``AbortE``, ``GetErrStatusE``, ``GetPropE``, ``OnMoveReportE``; they are executed
  at once, ahead of the queue). ``E0000`` is the server's tag for unsolicited
  errors.
* replies per tag: ``TTTTT &`` (received), ``TTTTT # data`` (zero or more),
  ``TTTTT ! Error(F1, F2, "F3", "F4")`` (severity, 4-digit number, the command
  that failed, the text), ``TTTTT %`` (transaction complete; also after an error).

Arguments: numbers (``[+-]`` digits, optional decimal point, optional exponent of
1-3 digits), strings in double quotes, and keyword paths with or without a
parenthesised argument list (``X(1.5)``, ``Tool.PtMeasPar.Speed()``,
``IJK(0, 0, 1)``, ``PartCsy``, ``E0010``). Spaces are allowed between tokens.

Errors raise ``DmeError(code, detail)``; ``ERRORS`` is the 1.4 table (number ->
default severity, text). Severity: 0 info, 1 warning (the command may still have
done its work), 2 error, 3 error needing ClearAllErrors, 9 fatal; the server
enters its error state at severity >= 2 (``needs_clear``).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

IPP_LINE_MAX = 65536  # the spec's buffer size (NIST: IPPSIZE)
DME_VERSION = "1.4"
UNSOLICITED_TAG = "E0000"

# number -> (default severity, text): I++ DME 1.4 (as in the NIST test suite's
# errorResponses.res, which has one response per predefined error).
ERRORS: dict[int, tuple[int, str]] = {
    0: (0, "Buffer full"),
    1: (2, "Illegal tag"),
    2: (2, "No space at pos. 6"),
    3: (2, "Reserved"),
    4: (2, "Reserved"),
    5: (2, "Reserved"),
    6: (2, "Transaction aborted (Use ClearAllErrors to Continue)"),
    7: (3, "Illegal character"),
    8: (3, "Protocol error"),
    500: (3, "Emergency stop"),
    501: (3, "Unsupported command"),
    502: (3, "Incorrect arguments"),
    503: (9, "Controller communications failure"),
    504: (1, "Argument out of range"),
    505: (3, "Argument not recognized"),
    506: (3, "Argument not supported"),
    507: (3, "Illegal command"),
    508: (3, "Bad context"),
    509: (3, "Bad argument"),
    510: (3, "Bad property"),
    511: (3, "Error processing method"),
    512: (1, "No daemons are active"),
    513: (2, "Daemon does not exist"),
    514: (2, "Use ClearAllErrors to continue"),
    515: (2, "Daemon already exists"),
    1000: (3, "Machine in error state"),
    1001: (2, "Illegal touch"),
    1002: (9, "Axis does not exist"),
    1003: (2, "No touch"),
    1004: (9, "Number of angles not supported on current device"),
    1005: (3, "Error during home"),
    1006: (2, "Surface not found"),
    1007: (3, "Theta out of range"),
    1008: (3, "Target position out of machine volume"),
    1009: (3, "Air pressure out of range"),
    1010: (2, "Vector has no norm"),
    1500: (3, "Failed to re-seat head"),
    1501: (3, "Probe not armed"),
    1502: (3, "Tool not found"),
    1503: (3, "Tool not defined"),
    2000: (3, "Tool not calibrated"),
    2001: (2, "Head error excessive force"),
    2002: (3, "Type of probe does not allow this operation"),
    2500: (3, "Machine limit encountered [Move Out Of Limits]"),
    2501: (3, "Axis not active"),
    2502: (3, "Axis position error"),
    2503: (9, "Scale read head failure"),
    2504: (3, "Collision"),
    2505: (2, "Specified angle out of range"),
    2506: (2, "Part not aligned"),
}

# The I++ DME 1.4 command set (NIST IppCmdRes.h, release 1.40).
ALL_COMMANDS = frozenset("""
AbortE AlignPart AlignTool CenterPart ChangeTool ClearAllErrors DisableUser EnableUser EndSession
EnumAllProp EnumProp EnumTools FindTool Get GetChangeToolAction GetCoordSystem GetCsyTransformation
GetDMEVersion GetErrorInfo GetErrStatusE GetMachineClass GetProp GetPropE GetXtdErrStatus GoTo Home
IsHomed IsUserEnabled LockAxis OnMoveReportE OnPtMeasReport OnScanReport PtMeas ReQualify
ScanInCylEndIsPlane ScanInCylEndIsSphere ScanInPlaneEndIsCyl ScanInPlaneEndIsPlane ScanInPlaneEndIsSphere
ScanOnCircle ScanOnCircleHint ScanOnLine ScanOnLineHint ScanUnknownHint SetCoordSystem SetCsyTransformation
SetProp SetTool StartSession StopAllDaemons StopDaemon TiltCenterPart TiltPart
""".split())
EVENT_COMMANDS = frozenset({"AbortE", "GetErrStatusE", "GetPropE", "OnMoveReportE"})

# Commands of the 1.4 set that do not apply to a 3-axis parallel machine with a fixed
# touch-trigger probe and no rotary table: answered with 0501 "Unsupported command".
NOT_APPLICABLE = {
    "ScanOnCircle": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "ScanOnCircleHint": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "ScanOnLine": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "ScanOnLineHint": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "ScanUnknownHint": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "ScanInCylEndIsPlane": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "ScanInCylEndIsSphere": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "ScanInPlaneEndIsCyl": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "ScanInPlaneEndIsPlane": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "ScanInPlaneEndIsSphere": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "OnScanReport": "scanning needs a scanning probe (the TP8 is touch-trigger)",
    "AlignPart": "no rotary table to align the part with",
    "CenterPart": "no rotary table",
    "TiltPart": "no rotary table",
    "TiltCenterPart": "no rotary table",
    "LockAxis": "the parallel kinematics cannot lock a Cartesian axis",
    "ReQualify": "no qualification routine behind the interface (use microcmm simulate --qualify)",
}


# --------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------
class DmeError(Exception):
    """An I++ error: ``code`` (ERRORS key), optional ``detail`` appended to the standard text."""

    def __init__(self, code: int, detail: str = "", severity: int | None = None):
        self.code = int(code)
        self.detail = str(detail)
        self.severity = ERRORS.get(self.code, (3, ""))[0] if severity is None else int(severity)
        super().__init__(self.text)

    @property
    def text(self) -> str:
        base = ERRORS.get(self.code, (3, "Error"))[1]
        return f"{base}: {self.detail}" if self.detail else base

    @property
    def needs_clear(self) -> bool:
        return self.severity >= 2


class LineError(DmeError):
    """A line that could not be parsed; ``tag`` is its tag if that much was valid, else None."""

    def __init__(self, code: int, detail: str = "", tag: str | None = None):
        super().__init__(code, detail)
        self.tag = tag


# --------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Arg:
    """One argument: ``kind`` "num" (``value`` float), "str" (``value`` str) or "call"
    (``name`` a dotted path, ``args`` a tuple of Arg or None without parentheses)."""

    kind: str
    value: object = None
    name: str = ""
    args: tuple | None = None

    @property
    def path(self) -> list[str]:
        return self.name.split(".") if self.name else []

    def is_call(self, name: str | None = None, nargs: int | None = None) -> bool:
        if self.kind != "call" or (name is not None and self.name != name):
            return False
        return nargs is None or (self.args is not None and len(self.args) == nargs)

    def __str__(self) -> str:
        if self.kind == "num":
            return fmt_num(self.value)
        if self.kind == "str":
            return f'"{self.value}"'
        if self.args is None:
            return self.name
        return f"{self.name}({', '.join(str(a) for a in self.args)})"


@dataclass(frozen=True)
class Command:
    tag: str
    name: str
    args: tuple = ()
    line: str = ""  # the line as received (without CR LF): the error's F3

    @property
    def event(self) -> bool:
        return self.tag.startswith("E")


_TAG_CMD = re.compile(r"^[0-9]{5}$")
_TAG_EVT = re.compile(r"^E[0-9]{4}$")
_NUM = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]{1,3})?(?![0-9eE.])")
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def check_tag(tag: str) -> bool:
    """True if ``tag`` is a valid client tag (command 00001-99999 or event E0001-E9999)."""
    if _TAG_CMD.match(tag):
        return tag != "00000"
    if _TAG_EVT.match(tag):
        return tag != "E0000"
    return False


class _Parser:
    def __init__(self, text: str, tag: str):
        self.s, self.i, self.tag = text, 0, tag

    def err(self, code: int, detail: str):
        raise LineError(code, f"{detail} at column {self.i + 7}", self.tag)

    def ws(self):
        while self.i < len(self.s) and self.s[self.i] in " \t":
            self.i += 1

    def peek(self) -> str:
        self.ws()
        return self.s[self.i] if self.i < len(self.s) else ""

    def expect(self, ch: str):
        if self.peek() != ch:
            self.err(502, f"expected {ch!r}")
        self.i += 1

    def args(self, close: str = ")") -> tuple:
        out = []
        if self.peek() == close:
            return ()
        while True:
            out.append(self.arg())
            c = self.peek()
            if c == ",":
                self.i += 1
                continue
            if c == close:
                return tuple(out)
            self.err(502, "expected ',' or ')'")

    def arg(self) -> Arg:
        c = self.peek()
        if c == '"':
            j = self.s.find('"', self.i + 1)
            if j < 0:
                self.err(509, "unterminated string")
            val = self.s[self.i + 1:j]
            if not val:
                self.err(509, "empty string")
            self.i = j + 1
            return Arg("str", val)
        m = _NUM.match(self.s, self.i)
        if m and c and (c in "+-." or c.isdigit()):
            self.i = m.end()
            try:
                v = float(m.group(0))
            except ValueError:
                self.err(509, f"bad number {m.group(0)!r}")
            if not math.isfinite(v):
                self.err(509, f"number out of range {m.group(0)!r}")
            return Arg("num", v)
        if c and (c in "+-." or c.isdigit()):
            self.err(509, "bad number")
        name = self.path()
        if self.peek() == "(":
            self.i += 1
            a = self.args()
            self.expect(")")
            return Arg("call", name=name, args=a)
        return Arg("call", name=name, args=None)

    def path(self) -> str:
        self.ws()
        parts = []
        while True:
            m = _IDENT.match(self.s, self.i)
            if not m:
                self.err(502, "expected a keyword")
            parts.append(m.group(0))
            self.i = m.end()
            if self.i < len(self.s) and self.s[self.i] == ".":
                self.i += 1
                continue
            return ".".join(parts)


def parse_line(line: str) -> Command:
    """Parse one client line (CR LF already stripped) into a Command; raises LineError."""
    line = line.rstrip("\r\n")
    if len(line) > IPP_LINE_MAX:
        raise LineError(0, f"line longer than {IPP_LINE_MAX} characters")
    for k, ch in enumerate(line):
        if not (" " <= ch <= "~" or ch == "\t"):
            tag = line[:5] if k >= 5 and check_tag(line[:5]) else None
            raise LineError(7, f"character {ord(ch):#04x} at column {k + 1}", tag)
    tag = line[:5]
    # A bad tag cannot be answered under its own tag: those errors go out as E0000.
    if not check_tag(tag):
        raise LineError(1, f"{tag!r} (commands 00001-99999, events E0001-E9999)", None)
    if len(line) < 6 or line[5] != " ":
        raise LineError(2, f"the tag must be 5 characters followed by a space: {line[:12]!r}", None)
    p = _Parser(line[6:], tag)
    p.ws()
    m = _IDENT.match(p.s, p.i)
    if not m:
        p.err(507, "expected a command name")
    name = m.group(0)
    p.i = m.end()
    if p.peek() != "(":
        p.err(502, "expected '(' after the command name")
    p.i += 1
    args = p.args()
    p.expect(")")
    if p.peek():
        p.err(507, "characters after the command's end")
    if name not in ALL_COMMANDS:
        raise LineError(507, f"unknown command {name!r}", tag)
    event = tag.startswith("E")
    if name in EVENT_COMMANDS and not event:
        raise LineError(1, f"{name} is an event command: it needs an event tag (E0001-E9999)", tag)
    if event and name not in EVENT_COMMANDS:
        raise LineError(1, f"{name} is not an event command: it needs a command tag (00001-99999)", tag)
    return Command(tag=tag, name=name, args=args, line=line)


# --------------------------------------------------------------------------
# Formatting
# --------------------------------------------------------------------------
def fmt_num(v: float, digits: int = 6) -> str:
    """A number on the wire: fixed point, ``digits`` decimals (mm: 1 nm), no '-0'."""
    s = f"{float(v):.{digits}f}"
    if float(s) == 0.0:
        s = s.lstrip("-")
    return s


def _q(text: str) -> str:
    return str(text).replace('"', "'").replace("\r", " ").replace("\n", " ")


def ack(tag: str) -> str:
    return f"{tag} &"


def done(tag: str) -> str:
    return f"{tag} %"


def data(tag: str, text: str) -> str:
    return f"{tag} # {text}"


def error(tag: str, err: DmeError, cause: str) -> str:
    """``TTTTT ! Error(severity, NNNN, "cause", "text")`` (cause: the command line, as NIST does)."""
    return f'{tag} ! Error({err.severity}, {err.code:04d}, "{_q(cause)}", "{_q(err.text)}")'


def xyz(values: dict, order=("X", "Y", "Z")) -> str:
    """``X(1.000000), Y(2.000000), Z(3.000000)`` for the keys present, in ``order``."""
    return ", ".join(f"{k}({fmt_num(values[k])})" for k in order if k in values)


def ijk(n) -> str:
    return "IJK(" + ", ".join(fmt_num(v) for v in n) + ")"


def parse_reply(line: str) -> tuple[str, str, str]:
    """A server line -> (tag, kind '&' | '%' | '#' | '!', rest). For tests and clients."""
    line = line.rstrip("\r\n")
    if len(line) < 7 or line[5] != " " or line[6] not in "&%#!":
        raise ValueError(f"not an I++ reply: {line!r}")
    return line[:5], line[6], line[8:] if len(line) > 8 else ""


_ERR = re.compile(r'^Error\(\s*(\d)\s*,\s*(\d{4})\s*,\s*"([^"]*)"\s*,\s*"([^"]*)"\s*\)$')


def parse_error(rest: str) -> tuple[int, int, str, str]:
    """``Error(F1, F2, "F3", "F4")`` -> (severity, number, cause, text)."""
    m = _ERR.match(rest.strip())
    if not m:
        raise ValueError(f"not an Error(...): {rest!r}")
    return int(m.group(1)), int(m.group(2)), m.group(3), m.group(4)


# --------------------------------------------------------------------------
# Argument helpers
# --------------------------------------------------------------------------
def no_args(cmd: Command):
    if cmd.args:
        raise DmeError(502, f"{cmd.name} takes no arguments")


def one_string(cmd: Command) -> str:
    if len(cmd.args) != 1:
        raise DmeError(502, f"{cmd.name} takes one argument")
    if cmd.args[0].kind != "str":
        raise DmeError(509, f"{cmd.name}: the argument must be a string")
    return str(cmd.args[0].value)


def axis_values(cmd: Command, allowed=("X", "Y", "Z"), extra=("IJK",)) -> dict:
    """``X(1), Y(2), IJK(0,0,1)`` -> {"X": 1.0, "Y": 2.0, "IJK": (0, 0, 1)}; each once."""
    out = {}
    for a in cmd.args:
        if a.kind != "call" or a.args is None:
            raise DmeError(502, f"{cmd.name}: bad argument {a}")
        if a.name in out:
            raise DmeError(502, f"{cmd.name}: {a.name} given twice")
        if a.name in extra and a.name == "IJK":
            if len(a.args) != 3 or any(x.kind != "num" for x in a.args):
                raise DmeError(502, f"{cmd.name}: IJK needs 3 numbers")
            out["IJK"] = tuple(float(x.value) for x in a.args)
        elif a.name in allowed:
            if len(a.args) != 1 or a.args[0].kind != "num":
                raise DmeError(509, f"{cmd.name}: {a.name} must be followed by a number in parentheses")
            out[a.name] = float(a.args[0].value)
        elif a.name in ("R", "Tool.A", "Tool.B", "Tool.C", "ER", "Q"):
            raise DmeError(506, f"{cmd.name}: {a.name} (no rotary table, no articulated head)")
        else:
            raise DmeError(502, f"{cmd.name}: unknown argument {a.name}")
    return out


def empty_keys(cmd: Command, allowed) -> list[str]:
    """``X(), Y(), Z()`` -> ["X", "Y", "Z"] (each once, each in ``allowed``)."""
    out = []
    for a in cmd.args:
        if a.kind != "call" or a.args is None or a.args:
            raise DmeError(502, f"{cmd.name}: bad argument {a} (expected e.g. X())")
        if a.name in out:
            raise DmeError(502, f"{cmd.name}: {a.name} given twice")
        if a.name not in allowed:
            if a.name in ("R", "Tool.A", "Tool.B", "Tool.C", "Q"):
                raise DmeError(506, f"{cmd.name}: {a.name} (no rotary table, no articulated head)")
            raise DmeError(502, f"{cmd.name}: unknown argument {a.name}")
        out.append(a.name)
    return out


# --------------------------------------------------------------------------
# Tool properties
# --------------------------------------------------------------------------
@dataclass
class Param:
    act: float
    default: float
    min: float
    max: float

    def get(self, sub: str) -> float:
        return {"Act": self.act, "Def": self.default, "Min": self.min, "Max": self.max}[sub]


PARAM_NAMES = {"GoToPar": ("Speed", "Accel"), "PtMeasPar": ("Speed", "Accel", "Approach", "Search", "Retract")}
SUBS = ("Act", "Def", "Max", "Min")


@dataclass
class ToolParams:
    """``GoToPar`` / ``PtMeasPar`` of one tool, wire units (mm, mm/s, mm/s^2)."""

    values: dict = field(default_factory=dict)  # "PtMeasPar.Speed" -> Param

    @staticmethod
    def for_machine(stage_max_speed: float, stage_max_accel: float, approach_speed: float,
                    approach_distance: float, approach_overrun: float, retract_distance: float,
                    tip_max_speed: float | None = None) -> "ToolParams":
        """Defaults from the machine and the job, SI in, mm out. ``tip_max_speed``: GoToPar.Speed's Max
        (= Def, "as fast as the stages go"; default the stage maximum)."""
        v, a = stage_max_speed * 1e3, stage_max_accel * 1e3
        vt = v if tip_max_speed is None else tip_max_speed * 1e3
        return ToolParams({
            "GoToPar.Speed": Param(vt, vt, 0.001, vt),
            "GoToPar.Accel": Param(a, a, 0.001, a),
            "PtMeasPar.Speed": Param(approach_speed * 1e3, approach_speed * 1e3, 0.001, 4.0),
            "PtMeasPar.Accel": Param(a, a, 0.001, a),
            "PtMeasPar.Approach": Param(approach_distance * 1e3, approach_distance * 1e3, 0.01, 49.0),
            "PtMeasPar.Search": Param(approach_overrun * 1e3, approach_overrun * 1e3, 0.01, 49.0),
            "PtMeasPar.Retract": Param(retract_distance * 1e3, retract_distance * 1e3, 0.01, 49.0),
        })

    def _split(self, path: list[str]) -> tuple[str, str]:
        if len(path) < 2 or path[0] not in PARAM_NAMES or path[1] not in PARAM_NAMES[path[0]]:
            raise DmeError(510, ".".join(path))
        if len(path) == 2:
            return ".".join(path), "Act"
        if len(path) == 3 and path[2] in SUBS:
            return ".".join(path[:2]), path[2]
        raise DmeError(510, ".".join(path))

    def get(self, path: list[str]) -> float:
        key, sub = self._split(path)
        return self.values[key].get(sub)

    def set(self, path: list[str], value: float) -> str:
        """Set ``GoToPar.Speed`` or ``GoToPar.Speed.Act``; returns the key. 0504 out of [Min, Max]."""
        key, sub = self._split(path)
        if sub != "Act":
            raise DmeError(509, f"{'.'.join(path)}: only the actual value (Act) can be set")
        p = self.values[key]
        if not (p.min <= value <= p.max):
            raise DmeError(504, f"{key} = {fmt_num(value, 4)} not in [{fmt_num(p.min, 4)}, {fmt_num(p.max, 4)}]")
        p.act = float(value)
        return key

    def enum(self, path: list[str]) -> list[tuple[str, str]]:
        """EnumProp: the direct children of ``path`` ([], ["GoToPar"], ["GoToPar", "Speed"])."""
        if not path:
            return [("GoToPar", "Property"), ("PtMeasPar", "Property")]
        if len(path) == 1 and path[0] in PARAM_NAMES:
            out = []
            for n in PARAM_NAMES[path[0]]:
                out += [(n, "Property"), (n, "Number")]
            return out
        self._split(path)
        if len(path) == 2:
            return [(s, "Number") for s in SUBS]
        raise DmeError(510, f"{'.'.join(path)} has no properties")

    def enum_all(self, path: list[str]) -> list[tuple[str, str]]:
        """EnumAllProp: every property below ``path``, names relative to it (NIST order)."""
        if len(path) == 2:
            self._split(path)
            return [(s, "Number") for s in SUBS]
        groups = list(PARAM_NAMES) if not path else [path[0]] if len(path) == 1 and path[0] in PARAM_NAMES \
            else None
        if groups is None:
            self._split(path)
            raise DmeError(510, f"{'.'.join(path)} has no properties")
        out = []
        for g in groups:
            pre = f"{g}." if not path else ""
            if not path:
                out.append((g, "Property"))
            for n in PARAM_NAMES[g]:
                out += [(f"{pre}{n}", "Number"), (f"{pre}{n}", "Property")]
                out += [(f"{pre}{n}.{s}", "Number") for s in SUBS]
        return out


def prop_query(arg: Arg) -> tuple[str, list[str]]:
    """``Tool.PtMeasPar.Speed()`` -> ("Tool", ["PtMeasPar", "Speed"]) (also FoundTool)."""
    if arg.kind != "call" or arg.args is None:
        raise DmeError(502, f"bad property {arg} (expected e.g. Tool.PtMeasPar.Speed())")
    path = arg.path
    if not path or path[0] not in ("Tool", "FoundTool"):
        raise DmeError(509, f"{arg.name}: the first part must be Tool or FoundTool")
    return path[0], path[1:]


# --------------------------------------------------------------------------
# Coordinate systems
# --------------------------------------------------------------------------
def euler_zxz(theta_deg: float, psi_deg: float, phi_deg: float) -> np.ndarray:
    """R = Rz(psi) Rx(theta) Rz(phi): the part axes (columns) in the machine csy."""
    t, p, f = np.radians([theta_deg, psi_deg, phi_deg])

    def rz(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    c, s = math.cos(t), math.sin(t)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return rz(p) @ rx @ rz(f)


@dataclass
class Frames:
    """I++ machine csy (mm) = our machine frame (m) shifted to the envelope centre; PartCsy on top.

    ``centre``: the work envelope's centre in our machine frame [m]. PartCsy:
    origin ``part_origin`` [mm, I++ machine csy] and Euler angles (theta, psi, phi)
    [deg] (z-x-z: R = Rz(psi) Rx(theta) Rz(phi)); p_machine = origin + R p_part.
    """

    centre: np.ndarray
    csy: str = "MachineCsy"
    part_origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    part_angles: tuple = (0.0, 0.0, 0.0)

    @property
    def R(self) -> np.ndarray:
        return euler_zxz(*self.part_angles) if self.csy == "PartCsy" else np.eye(3)

    def set_part(self, x0, y0, z0, theta, psi, phi):
        if not 0.0 <= theta <= 180.0:
            raise DmeError(1007, f"Theta = {fmt_num(theta, 3)} deg (0 .. 180)")
        for name, v in (("Psi", psi), ("Phi", phi)):
            if not -360.0 <= v <= 360.0:
                raise DmeError(504, f"{name} = {fmt_num(v, 3)} deg (-360 .. 360)")
        self.part_origin = np.array([x0, y0, z0], float)
        self.part_angles = (float(theta), float(psi), float(phi))

    def to_si(self, p_mm) -> np.ndarray:
        """A point in the current csy [mm] -> our machine frame [m]."""
        p = np.asarray(p_mm, float)
        if self.csy == "PartCsy":
            p = self.part_origin + self.R @ p
        return np.asarray(self.centre, float) + p * 1e-3

    def from_si(self, x_m) -> np.ndarray:
        """Our machine frame [m] -> the current csy [mm]."""
        p = (np.asarray(x_m, float) - np.asarray(self.centre, float)) * 1e3
        if self.csy == "PartCsy":
            p = self.R.T @ (p - self.part_origin)
        return p

    def dir_to_si(self, n) -> np.ndarray:
        return self.R @ np.asarray(n, float)

    def dir_from_si(self, n) -> np.ndarray:
        return self.R.T @ np.asarray(n, float)
