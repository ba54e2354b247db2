"""
A custom set-up
===============

Another cell: 30 cm wide and 15 cm tall, a camera tilted by 4 degrees. The scene is
rendered with :func:`pilevision.synth.render`, the calibration given by its four inner
corners (:func:`pilevision.from_corners`, as when the frame is not visible or you clicked
the corners yourself), and the fit compared with the truth.
"""

# %%
# Render a glass-bead pile (non-spherical beads, 39 deg, with a curved tail) in a
# 30 x 15 cm cell.
import matplotlib.pyplot as plt

import pilevision as pv
from pilevision.synth import Camera, Scene, render

scene = Scene(material="glass-nonspherical", angle_deg=39.0, gamma_per_s=20.0,
              v_cm_s=8.0, h_m_cm=9.0, x_p_cm=3.0,
              cell_w_cm=30.0, cell_h_cm=15.0)
camera = Camera(width=960, height=540, rotation_deg=4.0)
r = render(scene, camera, seed=1)

fig, ax = plt.subplots(figsize=(7, 4))
ax.imshow(r.image, cmap="gray")
ax.plot(*r.truth.corners_px.T, "r+", ms=12)
ax.set_title("the render and its inner corners (TL, TR, BR, BL)")
fig.tight_layout()

# %%
# The calibration from the four corners, in the order TL, TR, BR, BL, and the cell's size
# as (width, height) in cm.
cal = pv.from_corners(r.truth.corners_px, cell_size_cm=(30.0, 15.0),
                      image_size=(camera.width, camera.height))
print(f"{cal.px_per_cm:.2f} px/cm")

# %%
# The same options as ``pilevision fit``: the gamma is given (the preset has none), the
# angle is fitted.
res = pv.analyze_image(r.image, calibration=cal, material="glass-nonspherical",
                       gamma_per_s=20.0, response="srgb")
fit = res.fit
print(res.status, fit.model)
print(f"angle {fit.angle_deg:.2f} +- {fit.angle_err_deg:.2f} deg",
      f"(truth {scene.angle_deg})")
print(f"v     {fit.v_cm_s:.2f} +- {fit.v_err_cm_s:.2f} cm/s",
      f"(truth {scene.v_cm_s})")
print(f"h_m   {res.profile.h_m_cm:.2f} cm (truth {scene.h_m_cm})")
