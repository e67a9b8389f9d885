"""Before the measurement job moves anything on the machine (hw_interface/preflight.py,
diagrams/hardware_job.py): unhomed stages refused or homed first in a checked order, the
lasers checked against the stages and the kinematics, one URL per device.

Emulators backed by the simulated machine; a few seconds of real time per run (the jobs
are cut short with ``job.max_sim_time``: what matters is what happens before motion)."""
import numpy as np
import pytest

from analysis import kinematics as K
from analysis.machine import load_machine
from diagrams.hardware_job import read_points_csv, run_hardware_job
from diagrams.hardware_station import check_distinct_urls
from diagrams.job import station_weights
from diagrams.scenario import default_scenario, load_scenario
from hw_interface import preflight as PF
from hw_interface.sim_backends import start_emulators
from hw_interface.zaber.protocol import ZaberCommand

MOTION = {int(ZaberCommand.HOME), int(ZaberCommand.MOVE_ABSOLUTE), int(ZaberCommand.MOVE_RELATIVE),
          int(ZaberCommand.MOVE_AT_CONSTANT_SPEED), int(ZaberCommand.MOVE_TO_STORED_POSITION)}


def _short(*extra):
    return load_scenario(overrides=["plant=kinematic", "job.n_points=2", "job.max_sim_time=2.0", *extra])


def _motion_commands(emu):
    return [(raw[0], raw[1]) for raw in emu.zaber.received if raw[1] in MOTION]


# ------------------------------------------------------------------ pure checks
def test_consistency_check_names_a_swap_and_a_repeated_laser():
    sc = default_scenario()
    m = load_machine(sc.machine)
    w = station_weights(sc, m, 75)
    z = np.array([0.01, -0.02, 0.005])
    r = K.forward(m, z[None]).legs[0] - m.d
    assert PF.check_consistency(m, z, r, w).ok
    c = PF.check_consistency(m, z, r[[2, 1, 0]], w)
    assert not c.ok and "swapped" in c.reason and "a<-c" in c.reason and "c<-a" in c.reason, c.reason
    c = PF.check_consistency(m, z, np.full(3, r[1]), w)
    assert not c.ok and "same value" in c.reason, c.reason


def test_one_url_for_several_devices_is_refused_before_any_io(tmp_path, capsys):
    urls = {"motors": "/dev/pts/90", "laser_a": "/dev/pts/91", "laser_b": "/dev/pts/91", "laser_c": "/dev/pts/91",
            "probe": "rfc2217://127.0.0.1:1"}
    with pytest.raises(ValueError, match=r"/dev/pts/91 for laser_a, laser_b, laser_c"):
        check_distinct_urls(urls)
    from diagrams.cli import main

    rc = main(["measure", "--hardware", "--motors", "/dev/pts/90", "--lasers", "/dev/pts/91", "/dev/pts/91",
               "/dev/pts/91", "--probe", "rfc2217://127.0.0.1:1", "--out", str(tmp_path / "m"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "/dev/pts/91 for laser_a, laser_b, laser_c" in err, err
    res = run_hardware_job(_short(), tmp_path / "j", urls=urls)  # the API refuses it too, naming it
    assert not res.ok and res.mode == "FAULT" and "one URL given for several devices" in res.fault


def test_homing_plan_is_proven_where_the_lasers_pin_the_pose_and_says_so_where_they_do_not():
    sc = default_scenario()
    m = load_machine(sc.machine)
    low = np.array([-0.145, -0.145, -0.14])  # far below the part: every pose the lasers allow is clear
    plan = PF.plan_homing(m, low[None], tuple(sc.workpieces))
    assert plan.safe and plan.proven and len(plan.checked) == 1, plan.checked
    # At the reference pose the legs barely depend on the heights: poses near the sphere remain possible.
    r = K.forward(m, np.zeros((1, 3))).legs[0] - m.d
    plan = PF.homing_plan_from_lasers(m, r, tuple(sc.workpieces))
    assert plan.safe and not plan.proven and "NOT proven" in plan.describe()
    assert len(plan.checked) == len(PF.ORDERS) and all("safe from" in c for c in plan.checked)


# ------------------------------------------------------------------ through the emulators
def test_swapped_laser_urls_are_refused_before_any_motion(tmp_path):
    sc = _short()
    with start_emulators(sc, backed_by_sim=True, homed=True) as emu:
        urls = dict(emu.urls)
        urls["laser_a"], urls["laser_b"] = urls["laser_b"], urls["laser_a"]
        res = run_hardware_job(sc, tmp_path / "swapped", urls=urls, truth=emu.truth)
        moved = _motion_commands(emu)
    assert not res.ok and res.mode == "FAULT"
    assert "swapped" in res.fault and "a<-b" in res.fault and "nothing moved" in res.fault, res.fault
    assert moved == [], moved
    assert res.motors_stopped
    assert read_points_csv(tmp_path / "swapped" / "points.csv") == []


def test_unhomed_stages_are_refused_and_nothing_moves(tmp_path):
    sc = _short()
    with start_emulators(sc, backed_by_sim=True, homed=False) as emu:
        res = run_hardware_job(sc, tmp_path / "unhomed", urls=emu.urls, truth=emu.truth)
        moved = _motion_commands(emu)
    assert not res.ok and res.mode == "FAULT"
    assert "not homed" in res.fault and "--home" in res.fault, res.fault
    assert moved == []


def test_home_first_homes_in_the_planned_order_then_checks_the_setup(tmp_path):
    """Stages near their home (5 mm up) so that homing takes seconds; the job is cut short after it."""
    m = load_machine(default_scenario().machine)
    z0 = [m.stage.z_min + 0.005, m.stage.z_min + 0.004, m.stage.z_min + 0.006]
    sc = _short(f"initial_heights=[{z0[0]}, {z0[1]}, {z0[2]}]")
    with start_emulators(sc, backed_by_sim=True, homed=False) as emu:
        res = run_hardware_job(sc, tmp_path / "home", urls=emu.urls, truth=emu.truth, home=True)
        homes = [dev for dev, cmd in _motion_commands(emu) if cmd == int(ZaberCommand.HOME)]
        homed = [bool(s.mode & 128) for s in emu.zaber.stages]
    pf = res.report["hardware"]["preflight"]
    assert pf["homed_at_open"] is False, pf
    assert all(homed)
    # the order the plan chose, group by group (a group's Home commands go out together)
    expect = [1 + "abc".index(c) for g in pf["homing"]["groups"] for c in g]
    assert sorted(homes) == [1, 2, 3], homes
    if all(len(g) == 1 for g in pf["homing"]["groups"]):
        assert homes == expect, (homes, pf["homing"])
    assert len(pf["homing"]["checked"]) >= 1 and all("safe from" in c for c in pf["homing"]["checked"])
    assert pf["consistency"]["ok"] and pf["consistency"]["chi2"] < PF.CHI2_REFUSE
    assert "not homed" not in (res.fault or "")


def test_a_stylus_left_on_the_part_backs_off_along_the_surface_normal():
    """A run that faulted mid-touch leaves the stylus on the sphere: the back-off target is the
    retract distance off the surface, along its normal; a trigger far from every part is refused."""
    from analysis import workpieces as W

    sc = default_scenario()
    m = load_machine(sc.machine)
    wp, rb = sc.workpieces[0], float(m.probe.stylus_ball_radius)
    d = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    touching = np.asarray(wp.position) + d * (wp.radius + rb - 0.2e-3)  # 0.2 mm into the sphere
    z = K.inverse(m, touching[None]).z[0]
    target, why = PF.backoff_target(m, z, tuple(sc.workpieces), distance=2e-3)
    assert target is not None, why
    tip = K.forward(m, target[None]).tip[0]
    np.testing.assert_allclose(tip, np.asarray(wp.position) + d * (wp.radius + rb + 2e-3), atol=2e-5)
    fk = K.forward(m, target[None])
    gap = W.probe_clearance(tuple(sc.workpieces), fk.tip, fk.R[:, :, 2], rb, float(m.probe.stylus_length), 0.0)
    assert gap[0] == pytest.approx(2e-3, abs=2e-5)
    target, why = PF.backoff_target(m, np.zeros(3), tuple(sc.workpieces))  # 6 mm above the sphere
    assert target is None and "something else touches it" in why


def test_live_machine_homes_unhomed_stages_only_when_asked():
    """The machine behind the I++ DME server and the panel (``serve/panel --hardware --home``): on
    stages that powered up unhomed it refuses to start without ``home`` and, with it, homes them in
    the pre-flight before any command runs (stages 4-6 mm above home, so homing takes seconds)."""
    from diagrams.live_machine import SimMachine

    m = load_machine(default_scenario().machine)
    z0 = [m.stage.z_min + 0.005, m.stage.z_min + 0.004, m.stage.z_min + 0.006]
    sc = _short(f"initial_heights=[{z0[0]}, {z0[1]}, {z0[2]}]")
    with start_emulators(sc, backed_by_sim=True, homed=False) as emu:
        sm = SimMachine(sc, hardware=True, urls=emu.urls, truth=emu.truth)
        with pytest.raises(RuntimeError, match="not homed"):
            sm.start()
        sm.stop()
        assert _motion_commands(emu) == []
        sm = SimMachine(sc, hardware=True, urls=emu.urls, truth=emu.truth, home=True)
        try:
            sm.start()
            homed = [bool(s.mode & 128) for s in emu.zaber.stages]
            homes = sorted(dev for dev, cmd in _motion_commands(emu) if cmd == int(ZaberCommand.HOME))
        finally:
            sm.stop()
    assert all(homed) and homes == [1, 2, 3]
