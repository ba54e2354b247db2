"""FrameOptions: validated once, one line naming the option, a JSON form that reads back."""

from __future__ import annotations

import json
import math

import pytest

from pilevision.options import FrameOptions, check_corners


def test_defaults_and_json_round_trip():
    o = FrameOptions(material="sand", gamma_per_s=20, angle_deg=33.0, cell_size_cm=(40, 20),
                     corners=[[0, 0], [63, 0], [63, 47], [0, 47]], bootstrap=50)
    assert o.cell_size_cm == (40.0, 20.0) and o.corners[2] == (63.0, 47.0)
    d = json.loads(json.dumps(o.to_dict(), allow_nan=False))
    assert FrameOptions.from_dict(d) == o
    plain = FrameOptions().to_dict()
    assert "bootstrap" not in plain and "corners" not in plain    # written only when set
    assert FrameOptions.from_dict(plain) == FrameOptions()
    with pytest.raises(ValueError, match="unknown option"):
        FrameOptions.from_dict({"gama": 3})


@pytest.mark.parametrize("kw, words", [
    (dict(gamma_per_s=math.nan), "--gamma (gamma_per_s) must be a positive finite number"),
    (dict(gamma_per_s=math.inf), "--gamma"),
    (dict(angle_deg=95.0), "--angle (angle_deg)"),
    (dict(model="cone"), "--model"),
    (dict(flank="up"), "--flank"),
    (dict(material="unobtainium"), "--material"),
    (dict(funnel_outlet_cm=-3.0), "--funnel-outlet-cm"),
    (dict(bootstrap=1), "--bootstrap"),
    (dict(bootstrap=2.5), "--bootstrap"),
    (dict(response=math.inf), "--response"),
    (dict(response="srbg"), "--response"),
    (dict(cell_size_cm=(math.inf, 22.0)), "--cell-size"),
    (dict(cell_size_cm=(0, 22.0)), "--cell-size"),
])
def test_invalid_values_name_the_option_in_one_line(kw, words):
    with pytest.raises(ValueError) as e:
        FrameOptions(**kw)
    assert words in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("corners, words", [
    ([(0, 0), (63, 0), (63, math.nan), (0, 47)], "finite"),
    ([(0, 0), (63, 0), (0, 47), (63, 47)], "convex"),              # a bow-tie
    ([(0, 0), (0, 0), (63, 47), (0, 47)], "1 px apart"),
    ([(0, 0), (63, 0), (63, 47)], "four"),
])
def test_corners_must_make_a_cell(corners, words):
    with pytest.raises(ValueError, match=words):
        check_corners(corners)
    with pytest.raises(ValueError, match="--corners"):
        FrameOptions(corners=corners)


def test_either_turning_sense_is_a_cell():
    assert check_corners([(0, 0), (0, 47), (63, 47), (63, 0)])
