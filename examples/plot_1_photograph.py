"""
Fit a photograph
================

One photograph of a sugar pile (the bundled sample ``data/samples/sugar.jpg``, a render
of the paper's Fig. 2 with known truth) through the whole per-frame pipeline: find the
cell, extract the surface h(x) in cm, fit the BCRE quasi-static model.
"""

# %%
# :func:`pilevision.analyze_image` takes a path or an array and never raises for problems
# of the data: a failed frame has ``status == "failed"`` and a message.
from pathlib import Path

import matplotlib.pyplot as plt

import pilevision as pv
from pilevision.report import plot_fit_overlay

root = Path.cwd()
while not (root / "data" / "samples").is_dir() and root != root.parent:
    root = root.parent  # the gallery runs in examples/, a reader at the top
photo = root / "data" / "samples" / "sugar.jpg"

res = pv.analyze_image(photo, material="sugar", response="srgb",
                       source="data/samples/sugar.jpg")
print(res.status)
fit = res.fit
print(f"angle of repose {fit.angle_deg:.3f} +- {fit.angle_err_deg:.3f} deg")
print(f"a = v/gamma     {fit.a_cm:.3f} cm")
print(f"v               {fit.v_cm_s:.2f} +- {fit.v_err_cm_s:.2f} cm/s "
      f"(gamma = {fit.gamma_per_s:g} /s from the preset)")
print("flags:", list(res.profile.flags) + list(fit.flags))

# %%
# The sample's truth sits beside it (``sugar.json``): 45 deg, v = 11.5 cm/s at
# gamma = 23 /s, as in the paper. The extracted surface is a table with units in its
# column names (``valid`` marks the measured points):
prof = res.profile.to_frame()
print(prof[prof["valid"]].head())

# %%
# The measured surface and the curve fitted to its away flank (the one running away
# from the pour point), in the cell plane:
fig, ax = plt.subplots(figsize=(7, 3.5))
ok = prof["valid"]
x = prof["x_cm"].to_numpy()
ax.plot(x[ok], prof["h_cm"][ok], ".", ms=1.5, color="0.4", label="measured surface")
away = (x - fit.x_p_cm) * fit.direction >= 0
ax.plot(x[away], fit.h_fit(x[away]), "r-", lw=1, label="BCRE fit")
ax.set_xlabel("x (cm)")
ax.set_ylabel("h (cm)")
ax.set_aspect("equal")
ax.legend()
fig.tight_layout()

# %%
# The same overlay that ``pilevision fit --plot`` draws: the rectified photograph, the
# contour, the fit, the foot magnified, the residuals and the cot(alpha) diagnostic.
image = pv.read_image(photo)
fig = plt.figure(figsize=(12, 8.5), layout="constrained")
fig = plot_fit_overlay(image, res, fig=fig)
