"""
A growing pile
==============

A short video of a growing sand pile rendered with known truth
(:func:`pilevision.synth.render_growth`: 10 frames at 640x360), analysed frame by frame
with :func:`pilevision.run_batch`, and the table of v^2/2 against the funnel drop height
H behind the paper's Fig. 3b.
"""

# %%
# Render the video. The growth law gives the rolling velocity v as a function of the drop
# height H: v^2/2 = c0 + g_eff max(H - H*, 0).
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

import pilevision as pv
from pilevision.growth import fit_energy_vs_H, v_vs_H_table
from pilevision.synth import Camera, GrowthLaw, Scene, render_growth

work = Path(tempfile.mkdtemp())
scene = Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0, x_p_cm=5.0)
camera = Camera(width=640, height=360)
law = GrowthLaw(c0_cm2_s2=32.0, g_eff_cm_s2=4.0, H_star_cm=9.0)
truth = render_growth(work / "grow.mp4", scene, camera, law,
                      h_m_start_cm=5.0, h_m_end_cm=15.0, n_frames=10, fps=5.0)
print(pd.DataFrame(truth)[["frame", "h_m_cm", "H_cm", "v_cm_s"]].round(3))

# %%
# Analyse every frame. ``report=False`` writes only ``frames.csv``, the profiles and
# ``run.json`` (``pilevision report DIR`` would add the figures and ``report.html``); the
# serial executor keeps this example in one process.
summary = pv.run_batch(work / "grow.mp4", work / "out",
                       options={"material": "sand", "response": "srgb",
                                "funnel_outlet_cm": 22.0},
                       executor="serial", progress=False, report=False)
print(summary.counts)

frames = pd.read_csv(work / "out" / "frames.csv")
print(frames[["frame", "status", "h_m_cm", "H_cm", "angle_deg", "v_cm_s",
              "v_err_cm_s"]].round(3))

# %%
# The table of v^2/2 against H (``v_vs_H.csv`` in a full run) and the fit of a straight
# line against a line that levels off below H* (``summary.json`` in a full run). Ten
# frames are few: on the bundled 36-frame video H* comes out within 0.4 mm.
table = v_vs_H_table(frames)
print(table.drop(columns="source").round(3))
efit = fit_energy_vs_H(table["H_cm"], table["v_cm_s"], table["v_err_cm_s"])
print(f"preferred model: {efit.model} (levels off: {efit.levels_off})")
print(f"slope {efit.slope_cm_s2:.2f} +- {efit.slope_err_cm_s2:.2f} cm/s^2",
      f"(truth {law.g_eff_cm_s2:g})")
print(f"H*    {efit.H_star_cm:.2f} +- {efit.H_star_err_cm:.2f} cm",
      f"(truth {law.H_star_cm:g})")

fig, ax = plt.subplots(figsize=(6, 4))
err = table["v_cm_s"] * table["v_err_cm_s"]  # the error of v^2/2
ax.errorbar(table["H_cm"], table["half_v2_cm2_s2"], yerr=err, fmt="o",
            label="frames")
true = pd.DataFrame(truth)
ax.plot(true["H_cm"], true["v_cm_s"] ** 2 / 2, "k--", lw=1, label="truth")
ax.set_xlabel("H (cm)")
ax.set_ylabel("v$^2$/2 (cm$^2$/s$^2$)")
ax.legend()
fig.tight_layout()
