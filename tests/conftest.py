import os

import matplotlib
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")


from probing import FAST_PROBING

# the I++ DME sphere comparisons (tests/test_ippdme_session.py, tests/test_ippdme_hardware.py)
IPP_FAST = ["plant=kinematic", *FAST_PROBING]
IPP_N_POINTS = 9  # the program's pattern: the pole, the 22.5 and the first four of the 45 degree ring


@pytest.fixture(scope="session")
def ipp_sphere_reference():
    """``microcmm run sphere`` on the twin (kinematic, error sources on, the scenario's seed, IPP_FAST),
    the program's first IPP_N_POINTS points, with its task-specific uncertainty (30 trials): the reference
    both I++ DME sphere tests compare with (one run for both; the fit does not depend on the trials).
    Returns (program, scenario, result)."""
    from dataclasses import replace

    from diagrams.program import load_program
    from diagrams.program_run import run_program
    from diagrams.scenario import load_scenario

    program = load_program("sphere")
    program = replace(program, features=[replace(program.features[0], n_points=IPP_N_POINTS)])
    sc = load_scenario(None, overrides=IPP_FAST)
    ref = run_program(program, sc, None, plant="kinematic", n_trials=30)
    assert ref.ok, ref.fault
    return program, sc, ref
