"""Regenerate the README's pictures from the bundled samples.

    python scripts/make_readme_figures.py
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2

from pilevision.io.images import read_image
from pilevision.pipeline import analyze_image
from pilevision.report.overlay import plot_fit_overlay

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "data" / "samples"
OUT = ROOT / "docs" / "images"


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    img = cv2.imread(str(SAMPLES / "sugar.jpg"))
    cv2.imwrite(str(OUT / "sample_sugar.png"), cv2.resize(img, (960, 540),
                                                          interpolation=cv2.INTER_AREA))
    res = analyze_image(SAMPLES / "sugar.jpg", material="sugar", response="srgb",
                         source="data/samples/sugar.jpg")
    fig = plot_fit_overlay(read_image(SAMPLES / "sugar.jpg"), res)
    fig.savefig(OUT / "fig2_sugar.png", dpi=90)
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([sys.executable, "-m", "pilevision", "batch",
                        str(SAMPLES / "growing_sand.mp4"), "--out", f"{d}/run",
                        "--material", "sand", "--response", "srgb", "--funnel-outlet-cm",
                        "22", "-q"], check=False)
        for name in ("fig3b_energy_vs_H.png", "fig3a_profiles.png"):
            shutil.copy(Path(d) / "run" / "figures" / name, OUT / name)
    print(f"wrote the README figures to {OUT}")


if __name__ == "__main__":
    main()
