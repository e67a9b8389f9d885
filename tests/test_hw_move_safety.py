"""`microcmm hw move` makes the checks a job makes before anything moves (emulators backed by the simulation)."""
import numpy as np
import pytest

from analysis import kinematics as K
from analysis.machine import load_machine
from diagrams.cli import main
from diagrams.scenario import default_scenario
from hw_interface.sim_backends import start_emulators


@pytest.fixture(scope="module")
def emu():
    with start_emulators(default_scenario(), backed_by_sim=True, homed=True) as e:  # homed earlier this power cycle
        yield e


def _all(emu):
    """The device arguments of a move through the executor (it needs every device)."""
    u = emu.urls
    return ["--motors", u["motors"], "--lasers", u["laser_a"], u["laser_b"], u["laser_c"], "--probe", u["probe"]]


def _positions(emu):
    return np.array(emu.truth.truth()["carriage"])


def test_a_move_into_the_sphere_is_refused_and_nothing_moves(emu, capsys):
    sc = default_scenario()
    wp, rb = sc.workpieces[0], load_machine(sc.machine).probe.stylus_ball_radius
    inside = (np.asarray(wp.position) + [0.0, 0.0, wp.radius + rb - 2.5e-3]) * 1e3  # 2.5 mm into the sphere
    before = _positions(emu)
    rc = main(["hw", *_all(emu), "move", "--tip", *map(str, inside)])
    err = capsys.readouterr().err  # the executor's refusal: no transit keeps the keep-out margin
    assert rc == 2 and "refused before motion" in err and "keep-out margin" in err and "reference_sphere" in err, err
    np.testing.assert_allclose(_positions(emu), before, atol=1e-9)


@pytest.mark.parametrize("limit", ["leg_length", "laser_range"])
def test_an_unreachable_pose_is_refused_naming_the_limit(emu, capsys, limit):
    """A tip the inverse kinematics solves, inside every stage's travel, but beyond another limit
    (a leg longer than the machine's maximum, a laser out of its range): refused naming the
    limit, nothing moves."""
    m = load_machine(default_scenario().machine)
    rng = np.random.default_rng(0)
    T = np.asarray(m.envelope_centre, float) + rng.uniform(-0.15, 0.15, (20000, 3))
    pose = K.inverse(m, T)
    reach = K.reachability(m, pose)
    st = m.stage
    inside = np.all((pose.z >= st.z_min) & (pose.z <= st.z_max), axis=1)
    hit = [i for i in np.where(inside & ~reach.reachable)[0] if reach.reason[i].startswith(limit)]
    assert hit, f"no solvable tip within the travel violates {limit}"
    tip = T[hit[0]]
    before = _positions(emu)
    rc = main(["hw", *_all(emu), "move", "--tip", *map(str, tip * 1e3)])
    err = capsys.readouterr().err  # the executor's refusal names the limit of the unreachable target
    assert rc == 2 and "refused before motion" in err and "unreachable" in err and limit in err, err
    np.testing.assert_allclose(_positions(emu), before, atol=1e-9)


def test_a_trigger_during_a_move_stops_every_stage(emu, capsys):
    """A spurious trigger 0.2 s into a 5 mm move (1.25 s at 4 mm/s): the move stops, exit 1, the
    stage short of its target."""
    import threading
    import time

    before = _positions(emu)

    def trigger_once_moving():
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end and not emu.truth.stage_backend.is_moving(0):
            time.sleep(0.005)
        emu.inject("probe:spurious_at=0.2,spurious_ms=30")

    th = threading.Thread(target=trigger_once_moving, daemon=True)
    th.start()
    try:
        rc = main(["hw", "--motors", emu.urls["motors"], "--probe", emu.urls["probe"], "move", "--stage", "a",
                   "--by", "5"])
    finally:
        th.join(35.0)
        emu.clear_faults()
    err = capsys.readouterr().err
    assert rc == 1 and "probe triggered during the move" in err and "Stop sent to every stage" in err, err
    moved = _positions(emu) - before
    assert 0.0 < moved[0] < 4.0e-3, moved  # stopped well short of the 5 mm
    np.testing.assert_allclose(moved[1:], 0.0, atol=1e-6)
    rc = main(["hw", *_all(emu), "move", "--z", *map(str, before * 1e3)])  # back, as a GoTo of the executor
    out = capsys.readouterr()
    assert rc == 0 and "through the command executor" in out.out, out.err


def test_a_move_needs_the_probe_and_homed_stages(capsys):
    rc = main(["hw", "--motors", "/dev/null", "move", "--stage", "a", "--by", "1"])
    assert rc == 2 and "needs --probe" in capsys.readouterr().err
    sc = default_scenario()
    with start_emulators(sc, backed_by_sim=True, homed=False) as e:
        before = _positions(e)
        rc = main(["hw", "--motors", e.urls["motors"], "--probe", e.urls["probe"], "move", "--stage", "a",
                   "--by", "1"])
        err = capsys.readouterr().err
        assert rc == 2 and "not homed" in err, err
        u = e.urls
        rc = main(["hw", "--motors", u["motors"], "--lasers", u["laser_a"], u["laser_b"], u["laser_c"], "--probe",
                   u["probe"], "move", "--z", "0", "0", "0"])  # through the executor: its pre-flight refuses
        err = capsys.readouterr().err
        assert rc == 2 and "not homed" in err and "nothing moved" in err, err
        np.testing.assert_allclose(_positions(e), before, atol=1e-9)


def test_a_move_refuses_to_start_while_the_probe_is_triggered(emu, capsys):
    """Probe stuck triggered: a GoTo (--tip) and a one-stage jog are refused, exit 2, nothing moves."""
    m = load_machine(default_scenario().machine)
    before = _positions(emu)
    tip = K.forward(m, before[None]).tip[0] + [0.0, 0.0, 2e-3]  # 2 mm up: free space, reachable
    emu.inject("probe:stuck")
    try:
        rc1 = main(["hw", *_all(emu), "move", "--tip", *map(str, tip * 1e3)])
        err1 = capsys.readouterr().err
        rc2 = main(["hw", *_all(emu), "move", "--stage", "a", "--by", "1"])
        err2 = capsys.readouterr().err
    finally:
        emu.clear_faults()
    assert rc1 == 2 and "probe is triggered" in err1 and "nothing moved" in err1, err1
    assert rc2 == 2 and "probe is triggered" in err2 and "nothing moved" in err2, err2
    np.testing.assert_allclose(_positions(emu), before, atol=1e-9)


def test_a_trigger_during_a_goto_stops_every_stage(emu, capsys):
    """A spurious trigger 0.2 s into a GoTo 5 mm up (through the executor): the executor's interlock
    stops the stages and fails the move, exit 1, the tip short of its target."""
    import threading
    import time

    m = load_machine(default_scenario().machine)
    before = _positions(emu)
    tip0 = K.forward(m, before[None]).tip[0]
    goal = tip0 + [0.0, 0.0, 5e-3]

    def trigger_once_moving():
        t_end = time.monotonic() + 60.0
        while time.monotonic() < t_end and not any(emu.truth.stage_backend.is_moving(i) for i in range(3)):
            time.sleep(0.005)
        emu.inject("probe:spurious_at=0.2,spurious_ms=30")

    th = threading.Thread(target=trigger_once_moving, daemon=True)
    th.start()
    try:
        rc = main(["hw", *_all(emu), "move", "--tip", *map(str, goal * 1e3)])
    finally:
        th.join(65.0)
        emu.clear_faults()
    err = capsys.readouterr().err
    assert rc == 1 and "unexpected probe trigger" in err and "Stop sent to every stage" in err, err
    tip1 = K.forward(m, _positions(emu)[None]).tip[0]
    assert np.linalg.norm(tip1 - goal) > 1e-3, (tip1 - goal) * 1e3  # stopped well short of the goal
    rc = main(["hw", *_all(emu), "move", "--z", *map(str, before * 1e3)])  # back for the other tests
    assert rc == 0, capsys.readouterr().err
