"""Regression tests that run whole measurement-job diagrams (short scenarios).

Most use the kinematic station (fast); one short job runs the multibody plant.
Faults are provoked either by the scenario (an unreachable sphere) or by a
test-only injector between the station and the controller (a laser error, a
probe that stops triggering, an overtravel), after two points were measured.
"""
import csv
import json

import numpy as np
import pytest
from pydrake.systems.framework import BasicVector, LeafSystem

from analysis.statistics import CHI2_3_95
from diagrams.job import run_job
from diagrams.scenario import load_scenario

NO_DRIFT = ["devices.motors.per_move_bias=0", "devices.motors.per_move_sigma=0"]
from probing import FAST_PROBING  # noqa: E402 (tests/probing.py)


class FaultInjector(LeafSystem):
    """Passes a station output through; once ``after`` debounced rising edges of
    probe.triggered were seen (and 0.3 s passed), replaces element ``index`` by
    ``value``. A double touch gives two edges per point, so after=4 lets two
    points be measured first."""

    def __init__(self, size, index, value, after=4, debounce=0.3):
        super().__init__()
        self.index, self.value, self.after, self.debounce = index, value, after, debounce
        self._sig = self.DeclareVectorInputPort("signal", size)
        self._trig = self.DeclareVectorInputPort("triggered", 1)
        self._g = self.DeclareDiscreteState([0.0, -1e9, 0.0, 0.0])  # count, t of last edge, previous, armed
        self.DeclarePeriodicDiscreteUpdateEvent(1e-3, 0.0, self._update)
        self.DeclareVectorOutputPort("out", size, self._calc)

    def _update(self, context, state):
        n, t_last, prev, armed = context.get_discrete_state(self._g).get_value()
        t = context.get_time()
        now = self._trig.Eval(context)[0]
        if now > 0.5 and prev < 0.5 and t - t_last > self.debounce:
            n, t_last = n + 1, t
        if n >= self.after and t - t_last > self.debounce:
            armed = 1.0  # latched: from now on the signal is replaced
        state.get_mutable_vector(self._g).SetFromVector([n, t_last, now, armed])

    def _calc(self, context, out: BasicVector):
        v = np.array(self._sig.Eval(context), float)
        if context.get_discrete_state(self._g).get_value()[3] > 0.5:
            v[self.index] = self.value
        out.SetFromVector(v)


def injector(port, size, index, value):
    def interpose(builder, station):
        inj = builder.AddNamedSystem(f"inject_{port}", FaultInjector(size, index, value))
        builder.Connect(station.GetOutputPort(port), inj.get_input_port(0))
        builder.Connect(station.GetOutputPort("probe.triggered"), inj.get_input_port(1))
        return {port: inj.get_output_port(0)}

    return interpose


def _rows(out):
    with open(out / "points.csv") as f:
        return list(csv.DictReader(f))


def _scenario(*overrides):
    return load_scenario(overrides=["plant=kinematic", *overrides])


# --------------------------------------------------------------------------- accuracy
def test_ideal_sphere_25_points_sequential(tmp_path):
    """Ideal components: radius within 0.1 um of the truth, form error under 0.2 um."""
    res = run_job(_scenario("components.ideal=true", *FAST_PROBING), out_dir=tmp_path)
    assert res.ok and res.n_points == 25, res.fault
    assert abs(res.radius_error) < 0.1e-6
    assert res.form_error < 0.2e-6
    assert np.linalg.norm(res.fit.centre - res.true_centre) < 0.1e-6
    assert np.max(np.linalg.norm(res.errors, axis=1)) < 1e-9  # the estimate is exact
    rows = _rows(tmp_path)
    assert len(rows) == 25 and {"x_mm", "true_x_mm", "err_x_um", "sigma_x_um"} <= set(rows[0])
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["result"] == "done" and abs(rep["fit"]["radius_error_um"]) < 0.1
    assert rep["fit"]["probe_radius_compensation_mm"] == pytest.approx(2.0)
    for name in ("report.txt", "sphere.png", "positioning.csv"):
        assert (tmp_path / name).stat().st_size > 0


def test_ideal_coordinated_is_faster_and_as_accurate(tmp_path):
    res = run_job(_scenario("components.ideal=true", "job.controller=coordinated", "job.n_points=13", *FAST_PROBING),
                  out_dir=tmp_path)
    assert res.ok and res.n_points == 13
    assert abs(res.radius_error) < 0.1e-6 and res.form_error < 0.2e-6
    assert np.all(res.positioning_error < 1e-8)


def test_prototype_errors_within_the_error_model(tmp_path):
    """thesis_prototype components (per-move stage drift off, see the report): every
    error stays inside a generous multiple of the predicted covariance; a short job."""
    res = run_job(_scenario(*NO_DRIFT, "job.n_points=5", "random_seed=3"), out_dir=tmp_path)
    assert res.ok, res.fault
    assert np.all(np.isfinite(res.mahalanobis2))
    assert np.all(res.mahalanobis2 < 5 * CHI2_3_95)
    assert 5e-6 < np.sqrt(np.mean(np.sum(res.errors ** 2, axis=1))) < 300e-6


# --------------------------------------------------------------------------- faults
def _check_fault(res, out, words, n_before):
    assert not res.ok and res.mode == "FAULT"
    for w in words:
        assert w in res.fault, res.fault
    assert res.motors_stopped
    assert res.n_points == n_before
    assert len(_rows(out)) == n_before  # the points measured before the fault are on disk
    rep = json.loads((out / "report.json").read_text())
    assert rep["result"] == "fault" and rep["fault"] == res.fault


def test_fault_unreachable_target(tmp_path):
    sc = _scenario("components.ideal=true", "job.n_points=9", "workpieces.0.position=[-0.09, 0.0, -0.33]",
                   "workpieces.0.radius=0.02")
    res = run_job(sc, out_dir=tmp_path)
    _check_fault(res, tmp_path, ["unreachable", "mm"], 8)


@pytest.mark.parametrize("case", ["laser", "no_trigger", "overtravel"])
def test_fault_injected(tmp_path, case):
    port, size, index, value, words = {
        "laser": ("lasers.status", 3, 2, 16374.0, ["laser c", "16374"]),
        "no_trigger": ("probe.triggered", 1, 0, 0.0, ["did not trigger"]),
        "overtravel": ("probe.overtravel", 1, 0, 1.0, ["overtravel"]),
    }[case]
    res = run_job(_scenario("components.ideal=true", "job.n_points=4"), out_dir=tmp_path,
                  interpose=injector(port, size, index, value))
    _check_fault(res, tmp_path, words, 2)


def test_nominal_sphere_too_big_never_triggers(tmp_path):
    """The job's nominal sphere is 3 mm larger than the real one: the first approach ends empty."""
    res = run_job(_scenario("components.ideal=true", "job.n_points=2", "job.nominal_radius_offset=0.003"),
                  out_dir=tmp_path)
    _check_fault(res, tmp_path, ["did not trigger", "mm of travel"], 0)


# --------------------------------------------------------------------------- multibody, CLI
def test_multibody_short_job(tmp_path):
    res = run_job(load_scenario(overrides=["components.ideal=true", "plant=multibody", "job.n_points=2"]),
                  out_dir=tmp_path)
    assert res.ok and res.plant == "multibody" and res.n_points == 2
    assert np.max(np.linalg.norm(res.errors, axis=1)) < 1e-6


def test_cli_simulate(tmp_path):
    from diagrams.cli import main

    out = tmp_path / "sim"
    code = main(["simulate", "--plant", "kinematic", "--ideal", "--set", "job.n_points=2", "--out", str(out),
                 "--quiet", "--meshcat"])
    assert code == 0
    assert len(_rows(out)) == 2
    assert (out / "replay.html").stat().st_size > 10_000
    assert main(["simulate", "--set", "job.controller=zigzag", "--out", str(out), "--quiet"]) == 2


def test_job_benchmarks_figures():
    """The benchmark's figures exist, and the plant replaying the job's inputs matches it exactly."""
    from diagrams.benchmarks import job_benchmarks as benchmarks

    out = benchmarks(n_points=1)
    assert out["job_done"] and out["replay_exact"]
    for key in ("job_rtf", "bare_plant_rtf", "job_plant_replay_rtf", "job_vs_bare", "job_vs_replay",
                "multibody_station_rtf"):
        assert out[key] > 0
