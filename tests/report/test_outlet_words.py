"""The report says how H's funnel outlet was had as the frames' flags say: given, found in
the image (``outlet_measured``) or assumed at the top edge (``outlet_assumed``)."""

import html
import json

import pandas as pd
import pytest
from test_report import make_run

from pilevision.report.build import build_report


@pytest.mark.parametrize("given, measured, words, assumed", [
    (None, "all", "measured in the image", False),
    (None, "none", "assumed at the cell's top edge: give --funnel-outlet-cm", True),
    (None, "half", "measured in the image on 11 frames, on 11 assumed at the cell's top edge",
     True),
    (25.0, "none", "given", False),
])
def test_the_outlet_wording_follows_the_frames_flags(tmp_path, given, measured, words,
                                                     assumed):
    make_run(tmp_path)
    frames = pd.read_csv(tmp_path / "frames.csv", keep_default_na=False)
    ok = frames.index[frames["status"] == "ok"]
    seen = {"all": ok, "none": ok[:0], "half": ok[: len(ok) // 2]}[measured]
    codes = pd.Series("outlet_assumed", index=frames.index)
    codes[seen] = "outlet_measured"
    if given is not None:
        codes[:] = ""
    frames.loc[ok, "flag_codes"] = codes[ok]
    frames.loc[ok, "flags"] = codes[ok]
    frames.to_csv(tmp_path / "frames.csv", index=False)
    run = json.loads((tmp_path / "run.json").read_text())
    run["options"]["funnel_outlet_cm"] = given
    (tmp_path / "run.json").write_text(json.dumps(run))
    s = build_report(tmp_path, stages=0, overlay=0)
    assert s["funnel_outlet"].startswith(words) and s["funnel_outlet_assumed"] is assumed
    assert words in html.unescape((tmp_path / "report.html").read_text())
