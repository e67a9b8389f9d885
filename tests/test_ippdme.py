"""I++ DME 1.4 server: the codec on strings, NIST test-suite transcripts, and a TCP session end to end.

The end-to-end tests run one server (kinematic plant, ideal components, as fast
as possible) on 127.0.0.1 with port 0 and a real socket client.
"""
from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pytest

from diagrams.ippdme import protocol as P
from diagrams.ippdme.replay import NIST_ALL, NIST_DIFFERENT, NIST_SAME_STRUCTURE, Client, first_tag, open_session, prg_lines, replay_nist, structure, data_items

# The NIST suite's client programs and expected replies (tests/data/nist_ippdme/README.md).
NIST_DIR = Path(__file__).resolve().parent / "data" / "nist_ippdme"


# --------------------------------------------------------------------------
# Codec
# --------------------------------------------------------------------------
@pytest.mark.parametrize("line, name, nargs", [
    ("00001 StartSession()", "StartSession", 0),
    ("00080 PtMeas(X(1.33), Y(-2.6E01), Z(30.998), IJK(2,2,2))", "PtMeas", 4),
    ("00130 PtMeas(Z(+1.9473294E-01), X(-2.6E01), Y(0.77998))", "PtMeas", 3),
    ("00270 SetProp (FoundTool.GoToPar.Speed(6.45))", "SetProp", 1),
    ("00015 StopDaemon(E0010)", "StopDaemon", 1),
    ("E0060 OnMoveReportE(Dis(1), X(), Y(), Z())", "OnMoveReportE", 4),
    ("00010 SetCsyTransformation(PartCsy, 0, 0, 0, 0, 180, 0)", "SetCsyTransformation", 7),
    ("00010 GetChangeToolAction(\"Probe1\")", "GetChangeToolAction", 1),
])
def test_parse_good_lines(line, name, nargs):
    c = P.parse_line(line + "\r\n")
    assert (c.tag, c.name, len(c.args)) == (line[:5], name, nargs)
    assert c.line == line


def test_parse_argument_values():
    c = P.parse_line("00080 PtMeas(X(1.33), Y(-2.6E01), Z(.5), IJK(0, 0, 1.0))")
    v = P.axis_values(c)
    assert v == {"X": 1.33, "Y": -26.0, "Z": 0.5, "IJK": (0.0, 0.0, 1.0)}
    g = P.parse_line("00005 Get(Z(), X())")
    assert P.empty_keys(g, ("X", "Y", "Z")) == ["Z", "X"]
    s = P.parse_line('00010 ChangeTool("Probe1")')
    assert P.one_string(s) == "Probe1"
    q = P.parse_line("00040 GetProp(Tool.PtMeasPar.Accel(), Tool.PtMeasPar.Accel.Max())")
    assert [P.prop_query(a) for a in q.args] == [("Tool", ["PtMeasPar", "Accel"]),
                                                 ("Tool", ["PtMeasPar", "Accel", "Max"])]


@pytest.mark.parametrize("line, code, has_tag", [
    ("A2345 GoTo(X(3.1))", 1, False),        # bad tag character
    ("012345 GoTo(X(3.1))", 2, False),       # no space at position 6
    ("00000 GoTo(X(2.1))", 1, False),        # tag number out of range
    ("E0000 AbortE()", 1, False),            # E0000 is the server's
    ("0001", 1, False),
    ("05402 AbortE()", 1, True),             # an event command needs an event tag
    ("E5403 GoTo(X(0.1))", 1, True),         # and a command must not have one
    ("05601 CmdName()", 507, True),          # unknown command
    ("05401 GoTo(X(0.1))2", 507, True),      # characters after the end
    ("05501 GoTo(X(1,)", 502, True),
    ("05901 GoTo(\"hello)", 509, True),
    ("05801 GoTo(X(+1.1.2))", 509, True),
    ("05802 GoTo(X(+.))", 509, True),
    ("05804 GoTo(X(2.1E0001))", 509, True),  # exponent of 1-3 digits
    ("06201 GoTo(X(2.1 E2))", 502, True),    # no space inside a number
    ("00001 StartSession", 502, True),
    ("00001 Start\x01Session()", 7, True),
])
def test_parse_malformed_lines(line, code, has_tag):
    with pytest.raises(P.LineError) as exc:
        P.parse_line(line)
    assert exc.value.code == code
    assert (exc.value.tag is not None) == has_tag
    assert exc.value.severity == P.ERRORS[code][0]


def test_argument_errors():
    with pytest.raises(P.DmeError) as e:
        P.axis_values(P.parse_line("03304 PtMeas(X(1), X(2), Z(3))"))
    assert e.value.code == 502
    with pytest.raises(P.DmeError) as e:
        P.axis_values(P.parse_line("03303 PtMeas(X(), Y(2), Z(3))"))
    assert e.value.code == 509
    with pytest.raises(P.DmeError) as e:
        P.axis_values(P.parse_line("00090 GoTo(Tool.A(45.0))"))
    assert e.value.code == 506  # no articulated head
    with pytest.raises(P.DmeError) as e:
        P.prop_query(P.parse_line("02202 GetProp(Speed.PtMeasPar.Accel())").args[0])
    assert e.value.code == 509


def test_reply_formats():
    assert P.ack("00001") == "00001 &"
    assert P.done("E0010") == "E0010 %"
    assert P.data("00010", 'DMEVersion("1.4")') == '00010 # DMEVersion("1.4")'
    assert P.xyz({"X": 1.0, "Y": -2.5, "Z": 0.0}) == "X(1.000000), Y(-2.500000), Z(0.000000)"
    assert P.fmt_num(-0.0000001) == "0.000000"
    line = P.error("00070", P.DmeError(6), '00070 GoTo(X(20), Y("a"))')
    assert line == ('00070 ! Error(2, 0006, "00070 GoTo(X(20), Y(\'a\'))", '
                    '"Transaction aborted (Use ClearAllErrors to Continue)")')
    tag, kind, rest = P.parse_reply(line)
    assert (tag, kind) == ("00070", "!")
    assert P.parse_error(rest)[:2] == (2, 6)
    e = P.DmeError(501, "ScanOnLine: no scanning probe")
    assert e.text == "Unsupported command: ScanOnLine: no scanning probe" and e.severity == 3 and e.needs_clear
    assert not P.DmeError(512).needs_clear  # a warning


def test_error_table_is_the_nist_one():
    # errorResponses.res of the NIST suite: one response per predefined error (severity, number, text).
    nist = {0: (0, "Buffer full"), 1: (2, "Illegal tag"), 2: (2, "No space at pos. 6"),
            6: (2, "Transaction aborted (Use ClearAllErrors to Continue)"), 501: (3, "Unsupported command"),
            502: (3, "Incorrect arguments"), 504: (1, "Argument out of range"), 507: (3, "Illegal command"),
            508: (3, "Bad context"), 509: (3, "Bad argument"), 510: (3, "Bad property"),
            514: (2, "Use ClearAllErrors to continue"), 1006: (2, "Surface not found"),
            1008: (3, "Target position out of machine volume"), 1010: (2, "Vector has no norm"),
            1502: (3, "Tool not found"), 2002: (3, "Type of probe does not allow this operation")}
    for k, v in nist.items():
        assert P.ERRORS[k] == v
    assert len(P.ERRORS) == 50


def _params():
    return P.ToolParams.for_machine(0.004, 0.05, 1e-3, 2e-3, 1e-3, 2e-3)


def test_tool_properties():
    t = _params()
    assert t.get(["PtMeasPar", "Speed"]) == pytest.approx(1.0)  # mm/s
    assert t.get(["PtMeasPar", "Approach", "Def"]) == pytest.approx(2.0)
    assert t.get(["GoToPar", "Speed", "Max"]) == pytest.approx(4.0)
    assert t.set(["PtMeasPar", "Retract", "Act"], 3.0) == "PtMeasPar.Retract"
    assert t.get(["PtMeasPar", "Retract"]) == 3.0
    with pytest.raises(P.DmeError) as e:
        t.set(["GoToPar", "Speed"], 40.0)
    assert e.value.code == 504
    with pytest.raises(P.DmeError) as e:
        t.get(["PtMeasPar", "Dis"])
    assert e.value.code == 510
    # EnumProp / EnumAllProp rows as in the NIST EnumProp.res / EnumAllProp.res
    assert t.enum(["GoToPar"]) == [("Speed", "Property"), ("Speed", "Number"), ("Accel", "Property"),
                                   ("Accel", "Number")]
    assert t.enum(["GoToPar", "Speed"]) == [("Act", "Number"), ("Def", "Number"), ("Max", "Number"),
                                            ("Min", "Number")]
    rows = t.enum_all([])
    assert rows[:8] == [("GoToPar", "Property"), ("GoToPar.Speed", "Number"), ("GoToPar.Speed", "Property"),
                        ("GoToPar.Speed.Act", "Number"), ("GoToPar.Speed.Def", "Number"),
                        ("GoToPar.Speed.Max", "Number"), ("GoToPar.Speed.Min", "Number"),
                        ("GoToPar.Accel", "Number")]
    assert len(rows) == 2 + 7 * 6
    assert t.enum_all(["PtMeasPar"])[:2] == [("Speed", "Number"), ("Speed", "Property")]


def test_frames():
    f = P.Frames(centre=np.array([0.001, 0.0, -0.3]))
    x = f.to_si([1.0, 2.0, 3.0])
    assert np.allclose(x, [0.002, 0.002, -0.297])
    assert np.allclose(f.from_si(x), [1, 2, 3])
    f.csy = "PartCsy"
    # NIST SetCsyTransformation.res: the machine point (2, 3, 4) in rotated part systems
    f.set_part(0, 0, 0, 0, 180, 0)
    m = f.to_si([0, 0, 0]) * 0 + np.array([0.003, 0.003, -0.296])  # (2, 3, 4) mm in MachineCsy
    assert np.allclose(f.from_si(m), [-2, -3, 4])
    f.set_part(0, 0, 0, 0, 29, 151)
    assert np.allclose(f.from_si(m), [-2, -3, 4])
    f.set_part(0, 0, 0, 180, 0, 0)
    assert np.allclose(f.from_si(m), [2, -3, -4])
    f.set_part(5, 6, 7, 0, 0, 0)  # origin of PartCsy in MachineCsy (the NIST simulator adds it instead)
    assert np.allclose(f.from_si(m), [-3, -3, -3])
    assert np.allclose(f.to_si(f.from_si(m)), m)
    with pytest.raises(P.DmeError) as e:
        f.set_part(1, 1, 1, 200, 180, 180)
    assert e.value.code == 1007


# NIST test-suite programs (client lines): every line parses. Embedded so that the test
# runs without the suite; the mirror, when present, adds every .prg of the suite.
NIST_LINES = """
00001 StartSession()
00010 Home()
00020 ChangeTool("Probe1")
00030 SetProp(Tool.GoToPar.Speed(5))
00050 SetProp(Tool.PtMeasPar.Accel(50))
00070 OnPtMeasReport(X(), Y(), Z(), IJK())
00080 PtMeas(X(1.33), Y(-2.6E01), Z(30.998), IJK(2,2,2))
00090 PtMeas(X(1.33), IJK(0, 0, 1.0), Y(-2.6E01), Z(30.998))
00120 OnPtMeasReport(Z(), X(), Y(), Tool.A(), Tool.B(), Tool.C(), ER())
E0060 OnMoveReportE(Dis(1), X(), Y(), Z())
00070 GoTo(X(20), Y(40), Z(60))
E0090 AbortE()
00100 ClearAllErrors()
E0010 OnMoveReportE(Time(15),Dis(3),R(),X(),Y(),Z(),Tool.A(),Tool.B(),Tool.C())
00015 StopDaemon(E0010)
00130 StopAllDaemons()
00010 EnumAllProp(Tool())
00030 EnumAllProp(Tool.GoToPar())
00110 GetProp(FoundTool.GoToPar.Speed.Def(), Tool.PtMeasPar.Approach.Def())
00300 SetProp(Tool.PtMeasPar.Approach(2.77), Tool.PtMeasPar.Retract(2.09) , Tool.PtMeasPar.Search(1.508))
00010 AlignTool(0, -1, 0, 0.6, 0.0, 0.8, 30, 45)
00010 GetCsyTransformation(JogDisplayCsy)
00010 GetErrorInfo(0513)
09999 EndSession()
"""


def test_nist_program_lines_parse():
    lines = prg_lines(NIST_LINES)
    programs = sorted(NIST_DIR.glob("*.prg"))
    assert len(programs) == 60
    for path in programs:
        lines += prg_lines(path.read_text())
    for ln in lines:
        c = P.parse_line(ln)
        assert c.name in P.ALL_COMMANDS


# --------------------------------------------------------------------------
# End to end over TCP
# --------------------------------------------------------------------------
def _data(replies):
    return [r[8:] for r in replies if r[6] == "#"]


def _errors(replies):
    return [P.parse_error(r[8:]) for r in replies if r[6] == "!"]


@pytest.fixture(scope="module")
def server():
    from diagrams.ippdme.replay import twin_server

    srv, m = twin_server()  # kinematic plant, ideal components, as fast as possible, a free port
    yield srv, m, m.scenario
    srv.stop()
    m.stop()


def test_session_end_to_end(server):
    srv, m, sc = server
    c = Client(srv.address[:2])
    try:
        # Before StartSession: bad context.
        r = c.transaction("00001 Home()")
        assert r[0] == "00001 &" and r[-1] == "00001 %" and _errors(r)[0][1] == 508
        assert c.transaction("00002 StartSession()") == ["00002 &", "00002 %"]
        assert _errors(c.transaction("00003 ClearAllErrors()")) == []
        assert _data(c.transaction("00004 GetDMEVersion()")) == ['DMEVersion("1.4")']
        assert _data(c.transaction("00005 IsHomed()")) == ["IsHomed(0)"]
        r = c.transaction("00006 GoTo(X(0), Y(0), Z(0))")  # not homed yet
        assert _errors(r)[0][1] == 507
        assert _data(c.transaction("E0007 GetErrStatusE()")) == ["ErrStatus(1)"]
        c.transaction("00008 ClearAllErrors()")
        assert _data(c.transaction("E0009 GetErrStatusE()")) == ["ErrStatus(0)"]

        # A second client is refused clearly while this session is active.
        with socket.create_connection(srv.address[:2], timeout=5.0) as s2:
            line = s2.makefile("rb").readline().decode()
        assert line.startswith("E0000 ! Error(") and P.parse_error(line[8:].strip())[1] == 508

        assert c.transaction("00010 Home()") == ["00010 &", "00010 %"]
        assert _data(c.transaction("00011 IsHomed()")) == ["IsHomed(1)"]
        assert _data(c.transaction("00012 EnumTools()")) == ['"Probe1"', '"NoTool"', '"RefTool"']
        assert c.transaction('00013 ChangeTool("Probe1")') == ["00013 &", "00013 %"]
        r = _data(c.transaction("00014 GetProp(Tool.PtMeasPar.Speed(), Tool.Name())"))
        assert r == ['Tool.PtMeasPar.Speed(1.000000), Tool.Name("Probe1")']

        # GoTo above the sphere's pole; Get reports it (estimator at rest), in mm.
        wp = sc.workpieces[0]
        centre = np.asarray(m.machine.envelope_centre, float)
        pole = (np.asarray(wp.position, float) + wp.radius * np.array([0, 0, 1.0]) - centre) * 1e3  # [mm]
        above = pole + np.array([0, 0, 6.0])
        r = c.transaction(f"00015 GoTo(X({above[0]:.6f}), Y({above[1]:.6f}), Z({above[2]:.6f}))")
        assert r == ["00015 &", "00015 %"]
        got = _data(c.transaction("00016 Get(X(), Y(), Z())"))[0]
        xyz = [float(v.split("(")[1].rstrip(")")) for v in got.split(", ")]
        assert np.allclose(xyz, above, atol=1e-3)  # positioned to well under 1 um

        # PtMeas on the pole with IJK: the reported surface point within 1 um of the truth.
        c.transaction("00017 OnPtMeasReport(X(), Y(), Z(), IJK())")
        r = c.transaction(f"00018 PtMeas(X({pole[0]:.6f}), Y({pole[1]:.6f}), Z({pole[2]:.6f}), IJK(0, 0, 1))")
        assert r[0] == "00018 &" and r[-1] == "00018 %" and not _errors(r), r
        rep = _data(r)[0]
        vals = [float(v.split("(")[1].rstrip(")")) for v in rep.split(", ")[:3]]
        assert np.linalg.norm(np.array(vals) - pole) < 1e-3, (vals, pole)  # 1 um, in mm
        assert rep.endswith("IJK(0.000000, 0.000000, 1.000000)")
        # Without IJK: the approach is along the line from the probe (retracted above the pole).
        c.transaction("00019 OnPtMeasReport(X(), Y(), Z())")
        r = c.transaction(f"00020 PtMeas(X({pole[0]:.6f}), Y({pole[1]:.6f}), Z({pole[2]:.6f}))")
        vals = [float(v.split("(")[1].rstrip(")")) for v in _data(r)[0].split(", ")]
        assert len(vals) == 3 and np.linalg.norm(np.array(vals) - pole) < 1e-3

        # A command that does not apply: the not-supported error, then ClearAllErrors recovers.
        r = c.transaction("00021 ScanOnLine(1,2,3,4,5,6,7,8,9,10)")
        assert [e[:2] for e in _errors(r)] == [(3, 501)]
        r = c.transaction("00022 GoTo(Z(10))")
        assert _errors(r)[0][1] == 514  # error state until ClearAllErrors
        assert c.transaction("00023 ClearAllErrors()") == ["00023 &", "00023 %"]

        # AbortE stops a running GoTo (seen moving through an OnMoveReportE daemon).
        assert c.transaction("E0024 OnMoveReportE(Dis(0.5), X(), Y(), Z())") == ["E0024 &", "E0024 %"]
        n0 = len(c.lines)
        c.send("00025 GoTo(X(30), Y(30), Z(25))")
        c.wait(lambda ls: any(ln.startswith("E0024 # X(") for ln in ls[n0:]), 60.0)
        c.send("E0026 AbortE()")
        ls = c.wait(lambda ls: "E0026 %" in ls[n0:], 30.0)[n0:]
        goto = [ln for ln in ls if ln.startswith("00025 ")]
        assert goto[0] == "00025 &" and goto[-1] == "00025 %"
        errs = _errors(goto)
        assert errs and errs[0][:2] == (2, 6)
        assert ls.index("E0026 &") < ls.index(goto[-1]) < ls.index("E0026 %")  # NIST AbortE order
        time.sleep(0.3)
        got = _data(c.transaction("00027 Get(X(), Y(), Z())"))[0]
        here = np.array([float(v.split("(")[1].rstrip(")")) for v in got.split(", ")])
        assert np.linalg.norm(here - [30, 30, 25]) > 1.0  # stopped short of the target
        assert _data(c.transaction("E0028 GetErrStatusE()")) == ["ErrStatus(1)"]
        assert c.transaction("00029 StopDaemon(E0024)") == ["00029 &", "00029 %"]
        assert c.transaction("00030 ClearAllErrors()") == ["00030 &", "00030 %"]
        assert _data(c.transaction("E0031 GetErrStatusE()")) == ["ErrStatus(0)"]
        r = c.transaction(f"00032 GoTo(X({above[0]:.6f}), Y({above[1]:.6f}), Z({above[2]:.6f}))")
        assert r == ["00032 &", "00032 %"]  # recovered

        # Properties, coordinate systems, a target outside the envelope.
        assert c.transaction("00033 SetProp(Tool.PtMeasPar.Approach(3), Tool.PtMeasPar.Speed(2))")[-1] == \
            "00033 %"
        assert _data(c.transaction("00034 GetProp(Tool.PtMeasPar.Approach(), Tool.PtMeasPar.Speed.Act())")) == \
            ["Tool.PtMeasPar.Approach(3.000000), Tool.PtMeasPar.Speed.Act(2.000000)"]
        r = c.transaction("00035 EnumAllProp(Tool.PtMeasPar())")
        assert _data(r)[:2] == ['"Speed", "Number"', '"Speed", "Property"']
        c.transaction("00036 SetCoordSystem(PartCsy)")
        c.transaction(f"00037 SetCsyTransformation(PartCsy, {above[0]:.6f}, {above[1]:.6f}, {above[2]:.6f}, 0, 0, 0)")
        assert _data(c.transaction("00038 GetCoordSystem()")) == ["CoordSystem(PartCsy)"]
        got = _data(c.transaction("00039 Get(X(), Y(), Z())"))[0]
        assert np.allclose([float(v.split("(")[1].rstrip(")")) for v in got.split(", ")], 0, atol=1e-3)
        c.transaction("00040 SetCoordSystem(MachineCsy)")
        r = c.transaction("00041 GoTo(X(80))")
        assert _errors(r)[0][1] == 1008
        c.transaction("00042 ClearAllErrors()")
        assert c.transaction("09999 EndSession()") == ["09999 &", "09999 %"]
    finally:
        c.close()


def test_nist_start_session_transcript(server):
    """StartSession.prg of the NIST suite against StartSession.res (tags and & / % ordering)."""
    srv, _, _ = server
    c, r = open_session(srv.address[:2], "00010 StartSession()")
    try:
        got = r + c.transaction("00015 EndSession()") + c.transaction("00020 StartSession()") + \
            c.transaction("09999 EndSession()")
        expected = "00010 & 00010 % 00015 & 00015 % 00020 & 00020 % 09999 & 09999 %".split(" ")
        assert got == [f"{a} {b}" for a, b in zip(expected[::2], expected[1::2])]
        # malformed lines: E0000 when the tag is unusable, else & ! % under the tag
        n0 = len(c.lines)
        c.send("A2345 GoTo(X(3.1))")
        ls = c.wait(lambda ls: len(ls) > n0)[n0:]
        assert ls[0].startswith("E0000 ! Error(2, 0001,")
        r = c.transaction("05601 CmdName()")
        assert r[0] == "05601 &" and _errors(r)[0][:2] == (3, 507) and r[-1] == "05601 %"
    finally:
        c.close()


def test_nist_replay_structure(server):
    """Every NIST session (all 60 .prg with their .res): the listed ones (``NIST_DIFFERENT``, with the
    reason; tests/data/nist_ippdme/README.md) differ, each first at its listed tag; all others match."""
    srv, _, _ = server
    assert sorted(p.stem for p in NIST_DIR.glob("*.res")) == list(NIST_ALL)
    assert sorted(p.stem for p in NIST_DIR.glob("*.prg")) == list(NIST_ALL)
    assert not set(NIST_SAME_STRUCTURE) & set(NIST_DIFFERENT)
    results = replay_nist(srv.address[:2], names=NIST_ALL, data_dir=NIST_DIR)
    differing = {r.name: first_tag(r.detail) for r in results if not r.matched}
    assert differing == {k: v[0] for k, v in NIST_DIFFERENT.items()}, [r.row() for r in results if not r.matched]
    for r in results:
        assert "without CR LF" not in r.detail, r.row()
        if r.matched:
            assert r.got == structure(prg_lines((NIST_DIR / f"{r.name}.res").read_text()))


def test_cli_selftest(capsys, tmp_path):
    """``microcmm serve --selftest DIR``: the table, exit 0 when every session matches or differs as listed;
    a transcript changed (a new difference): exit 1, named. A few sessions (the full replay: above)."""
    import shutil

    from diagrams.cli import main

    for n in ("StartSession", "IsHomed", "GetDMEVersion", "StopAllDaemons"):
        for ext in (".prg", ".res"):
            shutil.copy(NIST_DIR / f"{n}{ext}", tmp_path / f"{n}{ext}")
    assert main(["serve", "--selftest", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "3 of 4 sessions match" in out and "1 differ as listed, 0 unexpected" in out
    assert "StopAllDaemons" in out and "0512" in out
    # IsHomed's 00020 without its data line: a new difference
    res = (tmp_path / "IsHomed.res").read_bytes()
    assert b"00020 # IsHomed(1)\r\n" in res
    (tmp_path / "IsHomed.res").write_bytes(res.replace(b"00020 # IsHomed(1)\r\n", b"", 1))
    assert main(["serve", "--selftest", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "IsHomed" in out and "DIFFERENT" in out and "UNEXPECTED: not listed" in out and "2 of 4" in out


@pytest.mark.parametrize("argv, words", [
    (["serve", "--emulate"], "need --hardware"),
    (["serve", "--hardware"], "no URL for motors"),
    (["serve", "--hardware", "--emulate", "--as-fast-as-possible"], "real time only"),
    (["serve", "--hardware", "--emulate", "--motors", "/dev/null"], "do not give --motors"),
    (["serve", "--hardware", "--emulate", "--timeout", "0"], "--timeout 0.0"),
    (["serve", "--selftest", "/nonexistent"], "not a directory"),
])
def test_cli_serve_bad_input_is_named(argv, words, capsys):
    from diagrams.cli import main

    assert main(argv) == 2
    assert words in capsys.readouterr().err


def _nums(data: str) -> list[float]:
    """All numbers of a data line: X(1), Y(2), IJK(3, 4, 5) -> [1, 2, 3, 4, 5]."""
    import re

    return [float(x) for x in re.findall(r"[-+]?\d+\.?\d*(?:[eE][-+]?\d+)?", re.sub(r"[A-Za-z]+\(", "(", data))]


def _rot_zxz(theta, psi, phi):
    """Rz(psi) Rx(theta) Rz(phi) [deg]: the part axes (columns) in MachineCsy (I++ 1.4.3 SetCsyTransformation)."""
    def rz(a):
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])

    c, s = np.cos(np.radians(theta)), np.sin(np.radians(theta))
    rx = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    return rz(psi) @ rx @ rz(phi)


def test_tools_frames_and_daemons_end_to_end(server):
    """Over TCP: FindTool / SetTool, tool not found (1502), PtMeas with NoTool / RefTool (2002), AlignTool,
    GetCsyTransformation with a rotation, PtMeas in PartCsy (checked against the transform), GoTo with a
    subset of axes, EnumProp, StopAllDaemons, GetPropE / GetErrStatusE answered during a GoTo, and
    OnMoveReportE with Time(t) and Dis(d) (report spacing against the rate / distance)."""
    srv, m, sc = server
    c, _ = open_session(srv.address[:2], "00001 StartSession()")
    try:
        assert c.transaction("00002 Home()")[-1] == "00002 %"
        # Tools
        assert c.transaction('00003 FindTool("RefTool")') == ["00003 &", "00003 %"]
        assert _data(c.transaction("00004 GetProp(FoundTool.Name(), FoundTool.AvrRadius())")) == \
            ['FoundTool.Name("RefTool"), FoundTool.AvrRadius(0.000000)']
        r = c.transaction('00005 FindTool("Probe9")')
        assert [e[:2] for e in _errors(r)] == [(3, 1502)] and "Probe9" in _errors(r)[0][3], r
        c.transaction("00006 ClearAllErrors()")
        wp = sc.workpieces[0]
        centre = np.asarray(m.machine.envelope_centre, float)
        pole = (np.asarray(wp.position, float) + wp.radius * np.array([0, 0, 1.0]) - centre) * 1e3  # [mm]
        for k, tool in enumerate(("NoTool", "RefTool")):
            assert c.transaction(f'0001{k} SetTool("{tool}")') == [f"0001{k} &", f"0001{k} %"]
            assert _data(c.transaction(f"0002{k} GetProp(Tool.Name())")) == [f'Tool.Name("{tool}")']
            r = c.transaction(f"0003{k} PtMeas(X({pole[0]:.6f}), Y({pole[1]:.6f}), Z({pole[2]:.6f}), IJK(0, 0, 1))")
            assert [e[:2] for e in _errors(r)] == [(3, 2002)], r
            c.transaction(f"0004{k} ClearAllErrors()")
        r = c.transaction('00015 SetTool("Nope")')
        assert [e[1] for e in _errors(r)] == [1502]
        c.transaction("00016 ClearAllErrors()")
        assert c.transaction('00017 SetTool("Probe1")')[-1] == "00017 %"
        assert _data(c.transaction("00018 AlignTool(0, 0.1, 1, 10)")) == ["IJK(0.000000, 0.000000, 1.000000)"]
        r = c.transaction("00019 AlignTool(1, 0, 0, 10)")
        assert [e[:2] for e in _errors(r)] == [(3, 2002)]
        c.transaction("00050 ClearAllErrors()")

        # EnumProp
        assert _data(c.transaction("00051 EnumProp(Tool.GoToPar())")) == \
            ['"Speed", "Property"', '"Speed", "Number"', '"Accel", "Property"', '"Accel", "Number"']

        # GoTo with a subset of axes: the others stay
        above = pole + np.array([3.0, -2.0, 6.0])
        assert c.transaction(f"00052 GoTo(X({above[0]:.6f}), Y({above[1]:.6f}), Z({above[2]:.6f}))")[-1] == \
            "00052 %"
        assert c.transaction(f"00053 GoTo(Z({above[2] + 4:.6f}))") == ["00053 &", "00053 %"]
        assert np.allclose(_nums(_data(c.transaction("00054 Get(X(), Y(), Z())"))[0]), above + [0, 0, 4], atol=1e-3)
        assert c.transaction(f"00055 GoTo(Y({above[1] + 3:.6f}), X({above[0] - 1:.6f}))")[-1] == "00055 %"
        assert np.allclose(_nums(_data(c.transaction("00056 Get(X(), Y(), Z())"))[0]), above + [-1, 3, 4], atol=1e-3)

        # PartCsy with a rotation: GetCsyTransformation gives it back; PtMeas in part coordinates
        origin, ang = np.array([5.0, -3.0, 2.0]), (30.0, 40.0, 50.0)  # theta, psi, phi [deg]
        R = _rot_zxz(*ang)
        c.transaction(f"00057 SetCsyTransformation(PartCsy, {origin[0]}, {origin[1]}, {origin[2]}, {ang[0]}, {ang[1]}, "
                      f"{ang[2]})")
        got = _data(c.transaction("00058 GetCsyTransformation(PartCsy)"))[0]
        assert got.startswith("GetCsyTransformation(") and got.endswith(")"), got
        assert np.allclose([float(x) for x in got[len("GetCsyTransformation("):-1].split(", ")],
                           list(origin) + list(ang), atol=1e-6)
        assert c.transaction("00060 SetCoordSystem(PartCsy)")[-1] == "00060 %"
        pole_part = R.T @ (pole - origin)  # p_machine = origin + R p_part
        n_part = R.T @ np.array([0, 0, 1.0])
        here_part = R.T @ (above + [-1, 3, 4] - origin)
        assert np.allclose(_nums(_data(c.transaction("00061 Get(X(), Y(), Z())"))[0]), here_part, atol=1e-3)
        c.transaction("00062 OnPtMeasReport(X(), Y(), Z(), IJK())")
        r = c.transaction(f"00063 PtMeas(X({pole_part[0]:.6f}), Y({pole_part[1]:.6f}), Z({pole_part[2]:.6f}), "
                          f"IJK({n_part[0]:.9f}, {n_part[1]:.9f}, {n_part[2]:.9f}))")
        assert not _errors(r), r
        v = _nums(_data(r)[0])
        assert np.linalg.norm(np.array(v[:3]) - pole_part) < 1e-3, (v, pole_part)  # 1 um, part coordinates
        assert np.allclose(v[3:], n_part, atol=1e-6)
        c.transaction("00064 SetCoordSystem(MachineCsy)")
        c.transaction("00065 OnPtMeasReport(X(), Y(), Z())")

        # Daemons: Time(t) and Dis(d) during a GoTo of 40 mm at 5 mm/s (sim time)
        assert c.transaction("00066 SetProp(Tool.GoToPar.Speed(5))")[-1] == "00066 %"
        start, goal = np.array([-20.0, 0.0, 20.0]), np.array([20.0, 0.0, 20.0])
        c.transaction(f"00067 GoTo(X({start[0]}), Y({start[1]}), Z({start[2]}))")
        t_rep, d_rep = 0.5, 2.0  # [s] simulated time, [mm]
        assert c.transaction(f"E0068 OnMoveReportE(Time({t_rep}), X(), Y(), Z())")[-1] == "E0068 %"
        assert c.transaction(f"E0069 OnMoveReportE(Dis({d_rep}), X(), Y(), Z())")[-1] == "E0069 %"
        n0, n_ev = len(c.lines), len(m.events())
        c.send(f"00070 GoTo(X({goal[0]}), Y({goal[1]}), Z({goal[2]}))")
        c.wait(lambda ls: any(x.startswith("E0068 # ") for x in ls[n0:]), 60.0)
        # event commands answer during the GoTo, before its %
        c.send("E0071 GetPropE(Tool.GoToPar.Speed())")
        c.send("E0072 GetErrStatusE()")
        ls = c.wait(lambda ls: "00070 %" in ls[n0:], 120.0)[n0:]
        assert ls.index("E0071 %") < ls.index("00070 %") and ls.index("E0072 %") < ls.index("00070 %")
        assert "E0071 # Tool.GoToPar.Speed(5.000000)" in ls and "E0072 # ErrStatus(0)" in ls
        assert not _errors([x for x in ls if x.startswith("00070 ")])
        goto = [e for e in m.events()[n_ev:] if e.command == "GoTo"]
        t_move = max(e.t for e in goto) - min(e.t for e in goto if e.status == "running")  # [s] sim
        chunk, v_max = m.chunk, 10.23  # [s] snapshot period; [mm/s] the tip's bound (GoToPar.Speed Max)
        pts_t = np.array([_nums(x[8:]) for x in ls if x.startswith("E0068 # ")])
        pts_d = np.array([_nums(x[8:]) for x in ls if x.startswith("E0069 # ")])
        # Time(t): one report per t of simulated time while moving (snapshots every chunk): the count
        n_t = t_move / (np.ceil(t_rep / chunk - 1e-9) * chunk)
        assert abs(len(pts_t) - n_t) <= 1.5, (len(pts_t), n_t, t_move)
        # Dis(d): consecutive reports at least d apart, at most d + one chunk of travel
        gaps = np.linalg.norm(np.diff(pts_d, axis=0), axis=1)
        assert len(gaps) >= int(np.linalg.norm(goal - start) / (d_rep + v_max * chunk)) - 1, gaps
        assert np.all(gaps >= d_rep - 1e-6) and np.all(gaps <= d_rep + v_max * chunk), gaps
        # StopAllDaemons: both gone; again: 0512, a warning (no error state)
        assert c.transaction("00073 StopAllDaemons()") == ["00073 &", "00073 %"]
        assert [e[1] for e in _errors(c.transaction("00074 StopDaemon(E0068)"))] == [513]
        c.transaction("00075 ClearAllErrors()")
        r = c.transaction("00076 StopAllDaemons()")
        assert [e[:2] for e in _errors(r)] == [(1, 512)]
        assert _data(c.transaction("E0077 GetErrStatusE()")) == ["ErrStatus(0)"]
        c.transaction("00078 SetProp(Tool.GoToPar.Speed(10.220322))")
        assert c.transaction("09999 EndSession()")[-1] == "09999 %"
    finally:
        c.close()


@pytest.mark.parametrize("argv, host, pace, warns", [
    (["--realtime"], "127.0.0.1", "real time", False),
    (["--as-fast-as-possible"], "127.0.0.1", "as fast as possible", False),
    (["--as-fast-as-possible", "--host", "::1"], "::1", "as fast as possible", False),  # IPv6 loopback
    (["--as-fast-as-possible", "--host", "0.0.0.0"], "127.0.0.1", "as fast as possible", True),
])
def test_cli_serve_smoke(argv, host, pace, warns):
    """``microcmm serve`` as a process: it prints its address, a client runs a short session (Home, Get),
    SIGTERM stops it with exit 0; a host that is not loopback gets the warning, loopback ones do not."""
    import signal
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "diagrams.cli", "serve", "--port", "0", "--ideal", "--plant",
                          "kinematic", "--quiet"] + argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        assert line.startswith("I++ DME 1.4 server on "), (line, p.stderr.read() if p.poll() is not None else "")
        assert pace in line and "MachineCsy origin = envelope centre" in line
        port = int(line.split(" on ")[1].split()[0].rsplit(":", 1)[1])
        c, _ = open_session((host, port), "00001 StartSession()", timeout=30.0)
        try:
            assert c.transaction("00002 Home()", 120.0) == ["00002 &", "00002 %"]
            assert len(_nums(_data(c.transaction("00003 Get(X(), Y(), Z())"))[0])) == 3
            assert c.transaction("00004 EndSession()") == ["00004 &", "00004 %"]
        finally:
            c.close()
        p.send_signal(signal.SIGTERM)
        assert p.wait(30) == 0
        err = p.stderr.read()
        assert ("WARNING: listening on 0.0.0.0, not loopback" in err) == warns, err
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)


def test_replay_structure_compares_the_data_items_present():
    """The replay's structure carries each # reply's item names (spec 1.4.3 6.3: the data of a reply is
    a list of items Name(values)), not their values: a reply missing Z, or giving IJK where none was
    asked, differs; other numbers do not; a list of strings of any length counts once."""
    assert data_items('X(1.0), Y(2.0), Z(3.0)') == "X,Y,Z"
    assert data_items('Tool.PtMeasPar.Speed(1.5)') == "Tool.PtMeasPar.Speed"
    assert data_items('"Probe1"') == "" and data_items('ErrStatus(0)') == "ErrStatus"
    assert data_items('X(1), IJK(0, 0, 1), ER("a, b(c)")') == "X,IJK,ER"
    a = structure(["00010 &", "00010 # X(1), Y(2), Z(3)", "00010 %"])
    assert a == structure(["00010 &", "00010 # X(-4.5), Y(0), Z(9)", "00010 %"])
    assert a != structure(["00010 &", "00010 # X(1), Y(2)", "00010 %"])
    assert a != structure(["00010 &", "00010 # X(1), Y(2), Z(3), IJK(0, 0, 1)", "00010 %"])
    assert structure(["00011 &", '00011 # "Probe1"', '00011 # "NoTool"', "00011 %"]) == \
        structure(["00011 &", '00011 # "BaseTool"', "00011 %"]) == {"00011": ["&", "#", "%"]}
