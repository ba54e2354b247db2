"""The documentation builds with warnings as errors, its examples run, and the pages
generated from the package (API, command line, tables, flags) are there."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.mark.skipif(importlib.util.find_spec("sphinx") is None,
                    reason="sphinx is not installed (pip install -e '.[docs]')")
def test_docs_build(tmp_path):
    for name in ("numpydoc", "sphinx_gallery"):
        assert importlib.util.find_spec(name), f"{name} missing: pip install -e '.[docs]'"
    out = tmp_path / "html"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "agg"}
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-d", str(tmp_path / "doctrees"), str(ROOT / "docs"), str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]

    for page in ("index", "install", "quickstart", "guide/photographs",
                 "guide/experiments", "guide/calibration", "guide/video",
                 "guide/synthetic", "reference/api", "reference/cli", "reference/tables",
                 "reference/flags", "validation", "references", "conventions",
                 "auto_examples/plot_1_photograph", "auto_examples/plot_2_growing_pile",
                 "auto_examples/plot_3_custom_setup"):
        assert (out / f"{page}.html").is_file(), page

    from pilevision.cli.app import COMMANDS
    from pilevision.flags import FLAGS
    from pilevision.tables import FRAME_COLUMNS

    cli = (out / "reference" / "cli.html").read_text()
    assert all(f"pilevision {c}" in cli for c in COMMANDS)
    assert "--funnel-outlet-cm" in cli
    flags = (out / "reference" / "flags.html").read_text()
    assert all(code in flags for code in FLAGS)
    tables = (out / "reference" / "tables.html").read_text()
    assert all(col in tables for col in FRAME_COLUMNS)
    api = out / "reference" / "api"
    assert (api / "pilevision.analyze_image.html").is_file()
    assert (api / "pilevision.synth.render.html").is_file()
    assert (api / "pilevision.batch.run_batch.html").is_file()
    # the examples ran: their figures are in the pages
    assert list((out / "_images").glob("sphx_glr_plot_2_growing_pile_*.png"))
