"""Tests of pilevision.fit.materials: the paper's Table 1."""

from __future__ import annotations

import math

import pytest

from pilevision.fit.materials import MATERIAL_NAMES, Material, get_material

TABLE1 = {  # name: (theta_c, grain size mm, tail, gamma)
    "glass-spherical": (30.0, 0.3, False, math.nan),
    "glass-nonspherical": (39.0, 1.25, True, math.nan),
    "pmma": (37.0, 0.475, True, math.nan),
    "sugar": (45.0, 0.8, True, 23.0),
    "sand": (39.0, 0.3, True, 20.0),
}


@pytest.mark.parametrize("name", sorted(TABLE1))
def test_table1_values(name):
    m = get_material(name.upper())
    angle, size, tail, gamma = TABLE1[name]
    assert isinstance(m, Material) and m.name == name
    assert m.angle_deg == angle and m.grain_size_mm == pytest.approx(size)
    assert m.has_tail is tail
    assert (math.isnan(m.gamma_per_s) and math.isnan(gamma)) or m.gamma_per_s == gamma
    assert m.grain_size_range_mm[0] <= m.grain_size_mm <= m.grain_size_range_mm[1]
    assert max(m.colour_rgb) < 0.2  # a dark tint: backlit, the pile is dark
    kw = m.fit_kwargs()
    assert kw["model"] == ("bcre" if tail else "wedge") and kw["angle_guess_deg"] == angle
    assert (kw["gamma_per_s"] is None) == math.isnan(gamma)


def test_pmma_range_and_aliases():
    assert get_material("PMMA").grain_size_range_mm == (0.45, 0.5)
    assert get_material("Glass Spherical") is get_material("glass_spherical")
    assert get_material("sand").t_r == pytest.approx(math.tan(math.radians(39)))


def test_unknown_material_lists_names():
    with pytest.raises(ValueError, match="material") as e:
        get_material("rice")
    assert all(n in str(e.value) for n in MATERIAL_NAMES)


def test_material_is_frozen():
    with pytest.raises(AttributeError):
        get_material("sugar").angle_deg = 40.0
