"""Machine presets: loading, validation, derived geometry."""
import math

import numpy as np
import pytest

from analysis.machine import dump_machine, load_machine, preset_names


@pytest.mark.parametrize("name", ["thesis_prototype", "recommended"])
def test_presets_load_and_beams_have_the_stated_angles(name):
    m = load_machine(name)
    U = m.beam_directions_body()
    np.testing.assert_allclose(np.linalg.norm(U, axis=1), 1.0, atol=1e-14)
    cos = [U[0] @ U[1], U[1] @ U[2], U[2] @ U[0]]
    np.testing.assert_allclose(cos, m.cos_beta, atol=1e-14)
    assert {"thesis_prototype", "recommended"} <= set(preset_names())


def test_prototype_values_come_from_the_thesis():
    m = load_machine("thesis_prototype")
    # Table 4 angles (deg) and Ch. 6.2.4 dead distances (mm).
    np.testing.assert_allclose(np.degrees([m.beta_ab, m.beta_bc, m.beta_ca]), [68.746, 68.545, 68.638], atol=1e-4)
    np.testing.assert_allclose(m.d * 1e3, [294.047, 289.906, 289.402])
    # Appendix B-1 lines, translated by the centroid of the z = 0 points.
    g = np.array([148.59, -253.75, 140.74])
    mm = np.array([3.3691, -220.11, -454.53])
    np.testing.assert_allclose(m.G[:, 0] * 1e3, g - g.mean(), atol=1e-3)
    np.testing.assert_allclose(m.G[:, 1] * 1e3, mm - mm.mean(), atol=1e-3)
    np.testing.assert_allclose(m.G[:, :2].mean(axis=0), 0.0, atol=1e-6)  # machine-frame origin


def test_dump_and_reload_roundtrip(tmp_path):
    m = load_machine("thesis_prototype")
    f = tmp_path / "mine.yaml"
    f.write_text(dump_machine(m))
    m2 = load_machine(f)
    assert dump_machine(m2) == dump_machine(m)


def _write_variant(tmp_path, old, new):
    from analysis.machine import preset_path

    text = preset_path("thesis_prototype").read_text()
    assert old in text
    f = tmp_path / "bad.yaml"
    f.write_text(text.replace(old, new))
    return f


def test_unknown_field_is_named(tmp_path):
    f = _write_variant(tmp_path, "leg_min: 0.330", "leg_minimum: 0.330")
    with pytest.raises(ValueError, match="leg_minimum"):
        load_machine(f)


def test_millimetres_instead_of_metres_is_caught(tmp_path):
    f = _write_variant(tmp_path, "leg_max: 0.500", "leg_max: 500")
    with pytest.raises(ValueError, match=r"leg_min/leg_max.*500"):
        load_machine(f)


def test_degrees_instead_of_radians_is_caught(tmp_path):
    f = _write_variant(tmp_path, "beta_ab: 1.1998440", "beta_ab: 68.746")
    with pytest.raises(ValueError, match=r"beta_ab.*68.746"):
        load_machine(f)


def test_impossible_angles_are_caught(tmp_path):
    # Three beams cannot have pairwise angles 10, 10 and 100 deg (triangle inequality on the sphere).
    f = tmp_path / "bad.yaml"
    from analysis.machine import preset_path

    text = preset_path("thesis_prototype").read_text()
    text = text.replace("beta_ab: 1.1998440", f"beta_ab: {math.radians(10):.7f}")
    text = text.replace("beta_bc: 1.1963359", f"beta_bc: {math.radians(10):.7f}")
    text = text.replace("beta_ca: 1.1979591", f"beta_ca: {math.radians(100):.7f}")
    f.write_text(text)
    with pytest.raises(ValueError, match="cannot have these mutual angles"):
        load_machine(f)


def test_laser_range_inconsistent_with_dead_distance_is_caught(tmp_path):
    f = _write_variant(tmp_path, "dead_distance: [0.294047, 0.289906, 0.289402]", "dead_distance: [0.1, 0.1, 0.1]")
    with pytest.raises(ValueError, match="laser readings at the reference pose"):
        load_machine(f)


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(ValueError, match="thesis_prototype"):
        load_machine("no_such_machine")
