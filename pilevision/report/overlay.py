"""The paper's Fig. 2, made better: the fit overlaid on the rectified photograph.

:func:`plot_fit_overlay` draws, for one analysed image, (a) the photograph rectified to
cell-plane cm with the extracted contour, the fitted curve and the straight
angle-of-repose line, (b) the residuals of the fitted flank, and (c) the cot(alpha)
against 1/h diagnostic, in which a BCRE/Alonso-Herrmann tail is a straight line of slope
a/t_r and intercept 1/t_r (a wedge is flat). Processing never plots: this module only
draws what :func:`pilevision.pipeline.analyze_image` returned.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from matplotlib.figure import Figure

from .._format import pm

__all__ = ["rectify", "plot_fit_overlay", "local_cot_alpha"]


def rectify(image, calibration, px_per_cm: float = 20.0, margin_cm: float = 0.5):
    """Warp the image onto the cell plane (for display only; analysis maps points).

    Returns ``(rectified, extent)`` with ``extent = (x0, x1, h0, h1)`` in cm, suitable
    for ``ax.imshow(rectified, extent=extent)``.
    """
    W, C = calibration.cell_w_cm, calibration.cell_h_cm
    x0, x1, h0, h1 = -margin_cm, W + margin_cm, -margin_cm, C + margin_cm
    nx, nh = int(round((x1 - x0) * px_per_cm)), int(round((h1 - h0) * px_per_cm))
    # destination pixel (j, i) -> cm (x0 + j/s, h1 - i/s)
    S = np.array([[1 / px_per_cm, 0, x0], [0, -1 / px_per_cm, h1], [0, 0, 1.0]])
    M = np.asarray(calibration.H_cm2px) @ S
    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img / 257).astype(np.uint8)
    if getattr(calibration, "k1", 0.0):
        # through the lens's distortion: each destination pixel's image position
        jj, ii = np.meshgrid(np.arange(nx, dtype=float), np.arange(nh, dtype=float))
        u, v = calibration.cm_to_px(x0 + jj / px_per_cm, h1 - ii / px_per_cm)
        out = cv2.remap(img, u.astype(np.float32), v.astype(np.float32), cv2.INTER_LINEAR)
    else:
        out = cv2.warpPerspective(img, M, (nx, nh),
                                  flags=cv2.INTER_AREA | cv2.WARP_INVERSE_MAP)
    return out, (x0, x1, h0, h1)


def local_cot_alpha(x_cm, h_cm, window_cm: float = 0.6):
    """cot of the local slope angle along a flank, by local linear fits.

    Returns ``(h_mid, cot_alpha)`` for points where the slope is resolved.
    """
    x = np.asarray(x_cm, float)
    h = np.asarray(h_cm, float)
    order = np.argsort(x)
    x, h = x[order], h[order]
    if x.size < 8:
        return np.array([]), np.array([])
    dx = np.median(np.diff(x))
    k = max(3, int(round(window_cm / max(dx, 1e-9))) // 2)
    hm, cot = [], []
    for i in range(k, x.size - k, max(1, k // 2)):
        xs, hs = x[i - k:i + k + 1], h[i - k:i + k + 1]
        slope = np.polyfit(xs - xs.mean(), hs, 1)[0]
        if abs(slope) > 1e-3:
            hm.append(hs.mean())
            cot.append(1.0 / abs(slope))
    return np.asarray(hm), np.asarray(cot)


def _tail_inset(ax, rect, extent, x, h, fit, prof):
    """Magnify the foot of the fitted flank, where the tail departs from the wedge (none
    for a flank that meets a wall before the floor)."""
    d = int(getattr(fit, "direction", getattr(prof, "away", 1)))
    t_r = math.tan(math.radians(fit.angle_deg))
    x_wedge_foot = fit.x_p_cm + d * fit.h_m_cm / t_r
    if not 0.0 < x_wedge_foot < float(prof.calibration.cell_w_cm):
        return      # the flank ends at a wall, above the floor: it has no foot to show
    x0, x1 = sorted((x_wedge_foot - d * 3.5, x_wedge_foot + d * 3.0))
    ins = ax.inset_axes([0.40, 0.30, 0.33, 0.42])
    ins.imshow(rect, extent=extent, cmap="gray" if rect.ndim == 2 else None, origin="upper",
               interpolation="nearest")
    sel = (x >= x0) & (x <= x1)
    ins.plot(x[sel], h[sel], ".", ms=3, color="#00c8ff", zorder=4)
    xx = np.linspace(x0, x1, 300)
    ins.plot(xx, fit.h_fit(xx), "-", color="#e8194b", lw=1.2, zorder=5)
    ins.plot(xx, np.clip(fit.h_m_cm - d * (xx - fit.x_p_cm) * t_r, -1, None), "--",
             color="#ffd400", lw=1.0)
    ins.set_xlim(x0, x1)
    ins.set_ylim(-0.2, 3.2)
    ins.set_aspect("auto")
    ins.tick_params(labelsize=7)
    ins.set_title("foot of the flank (zoom)", fontsize=8)
    ins.set_xlabel("x (cm)", fontsize=7, labelpad=1)
    ins.set_ylabel("h (cm)", fontsize=7, labelpad=1)
    ax.indicate_inset_zoom(ins, edgecolor="#444")


def plot_fit_overlay(image, result, *, fig: Figure | None = None,
                     px_per_cm: float = 20.0) -> Figure:
    """Draw the fit of one image: rectified photo + contour + fit, residuals, cot(alpha).

    Parameters
    ----------
    image : ndarray
        The photograph as read (grey or RGB).
    result : FrameResult
        From :func:`pilevision.pipeline.analyze_image`; needs a calibration and a profile.
    fig : matplotlib Figure, optional
        Drawn into when given; else a new 12 x 8.5 in Figure (no pyplot state).

    Returns
    -------
    Figure
    """
    cal, prof, fit = result.calibration, result.profile, result.fit
    if cal is None or prof is None:
        raise ValueError(f"{result.source}: nothing to draw ({result.message})")
    fig = fig or Figure(figsize=(12, 8.5), layout="constrained")
    gs = fig.add_gridspec(2, 2, height_ratios=[2.2, 1], width_ratios=[1.6, 1])
    ax = fig.add_subplot(gs[0, :])
    ax_res = fig.add_subplot(gs[1, 0])
    ax_cot = fig.add_subplot(gs[1, 1])

    rect, extent = rectify(image, cal, px_per_cm)
    ax.imshow(rect, extent=extent, cmap="gray" if rect.ndim == 2 else None,
              origin="upper", interpolation="antialiased")
    x, h = np.asarray(prof.x_cm), np.asarray(prof.h_cm)
    ok = np.asarray(prof.valid) & np.isfinite(h)
    contour = dict(ms=2.2, color="#00c8ff", label="extracted surface", zorder=4)
    ax.plot(x[ok], h[ok], ".", **contour)
    if (~ok).any():
        ax.plot(x[~ok], np.full((~ok).sum(), 0.15), "|", ms=4, color="#ff9900",
                label="columns dropped (hidden/flagged)")
    fitted = fit is not None and fit.success
    which = getattr(fit, "flank", "away") if fit is not None else "away"
    # the fitted flanks: (name, direction, peak offset) each
    sides = ([(w, int(d), float(xp)) for w, (d, xp, *_) in zip(("away", "toward"),
                                                                fit.curves)]
             if fitted and which == "both" and len(fit.curves) == 2 else
             [(which, int(getattr(fit, "direction", getattr(prof, "away", 1))),
               fit.x_p_cm if fit is not None else math.nan)])
    which = "away" if which not in ("away", "toward") else which
    if fitted:
        t_r = math.tan(math.radians(fit.angle_deg))
        for k, (w, d, xp) in enumerate(sides):
            xf, _ = prof.flank(w)
            s_end = float(np.nanmax(d * (np.asarray(xf) - xp))) if len(xf) else 10.0
            # 2 cm past the data, except the toward flank of a both-flank fit (its wall)
            beyond = 0.0 if (len(sides) > 1 and w == "toward") else 2.0
            xx = xp + d * np.linspace(0, s_end + beyond, 600)
            ax.plot(xx, fit.h_fit(xx), "-", color="#e8194b", lw=1.1, alpha=0.9, zorder=5,
                    label=None if k else f"{fit.model} fit")
            ax.plot(xx, fit.h_m_cm - d * (xx - xp) * t_r, "--", color="#ffd400", lw=1.2,
                    label=None if k else f"straight slope at {fit.angle_deg:.1f}°")
    ax.plot([prof.x_peak_cm], [prof.h_m_cm], "^", color="#e8194b", ms=8, mec="k",
            label=f"peak h_m = {prof.h_m_cm:.2f} cm")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("x from the left inner wall (cm)")
    ax.set_ylabel("h above the floor (cm)")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    if fitted:
        _tail_inset(ax, rect, extent, x[ok], h[ok], fit, prof)
    if fitted:
        angle_fixed = result.options.get("angle_deg") is not None
        angle = pm(fit.angle_deg, fit.angle_err_deg, 2, "°", fixed=angle_fixed)
        title = (f"{result.source}  —  θc = {angle},"
                 f"  tail l_e = {pm(fit.tail_length_cm, fit.tail_length_err_cm, 3, 'cm')},"
                 f"  v = {pm(fit.v_cm_s, fit.v_err_cm_s, 2, 'cm/s')}"
                 f" (γ = {fit.gamma_per_s:g}/s),  H = {result.H_cm:.2f} cm,"
                 f"  rms {fit.rms_residual_cm * 10:.2f} mm")
    else:
        title = f"{result.source}: {result.message or 'not fitted'}"
    ax.set_title(title, fontsize=9.5)

    # residuals of the fitted flank(s)
    if fitted:
        pts = [prof.flank(w) for w, _, _ in sides]
        xf = np.concatenate([np.asarray(p[0], float) for p in pts])
        hf_data = np.concatenate([np.asarray(p[1], float) for p in pts])
        res = (hf_data - fit.h_fit(xf)) * 10
        mad = 1.4826 * float(np.nanmedian(np.abs(res - np.nanmedian(res))))
        lim = max(0.05, 8 * mad)
        inside = np.abs(res) <= lim
        ax_res.plot(xf[inside], res[inside], ".", ms=2, color="#1f77b4",
                    label=f"robust scatter {mad:.3f} mm")
        out = ~inside & np.isfinite(res)
        label = f"{int(out.sum())} beyond ±{lim:.2f} mm (drawn at the edge)"
        for sign, marker in ((1, "^"), (-1, "v")):  # so that no point is hidden
            sel = out & (np.sign(res) == sign)
            if sel.any():
                ax_res.plot(xf[sel], np.full(sel.sum(), sign * lim * 0.95), marker, ms=4,
                            color="#d62728", label=label)
                label = None
        ax_res.axhline(0, color="k", lw=0.8)
        ax_res.set_ylim(-lim, lim)
        ax_res.legend(fontsize=7, loc="upper right")
    ax_res.set_xlabel("x (cm)")
    ax_res.set_ylabel("h − fit (mm)")
    ax_res.set_title("residuals of the fitted flank" + ("s" if len(sides) > 1 else ""),
                     fontsize=9)

    # cot(alpha) against 1/h: straight for a BCRE tail
    xf, hf_data = prof.flank(which)
    hm, cot = local_cot_alpha(xf, hf_data)
    keep = hm > 0.05
    ax_cot.plot(1 / hm[keep], cot[keep], ".", ms=3, color="#555", label="data (local slope)")
    if fitted:
        t_r = math.tan(math.radians(fit.angle_deg))
        inv = np.linspace(0, max(1 / max(hm[keep].min(), 0.2), 1) if keep.any() else 5, 50)
        ax_cot.plot(inv, 1 / t_r + (fit.a_cm / t_r) * inv, "-", color="#e8194b",
                    label=f"1/t_r + (a/t_r)/h, a = {fit.a_cm:.3f} cm")
    ax_cot.set_xlabel("1/h (1/cm)")
    ax_cot.set_ylabel("cot α")
    ax_cot.set_title("cot α against 1/h (tail diagnostic)", fontsize=9)
    if keep.any():
        ax_cot.set_xlim(0, min(np.percentile(1 / hm[keep], 98) * 1.1, 20))
        ax_cot.set_ylim(0, np.percentile(cot[keep], 98) * 1.2)
    ax_cot.legend(fontsize=8)
    return fig
