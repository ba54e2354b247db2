"""Bottom corners the pile hides, inferred from the walls, the top edge and the cell's size.

When the pile covers most or all of the floor edge, the floor line cannot be fitted on its
own. The bottom corners still lie on the two wall lines (seen above the pile); where along
them follows from the cell's known size and a model of the camera: a camera with square
pixels seeing a plane maps it by a homography whose Jacobian is a similarity at one point of
the image (the photogrammetric isocentre, near the image's centre for a camera roughly
square-on to the cell). :func:`infer_bottom_corners` puts that point at the image's centre
with a prior spread (:data:`ISOCENTRE_SIGMA`, a share of the image's width), and fits it
together with whatever floor-edge points remain visible: the bottom corners, with their
covariance from the line fits, the floor points and the prior.

The uncertainty is honest for cameras that keep the cell nearly square-on: with no
perspective (parallel walls) the model leaves nothing free; a strong keystone makes the
inferred corners uncertain by pixels, and says so.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import optimize

from .calibration import _homography
from .lines import _intersect

__all__ = ["infer_bottom_corners", "ISOCENTRE_SIGMA"]

#: 1-sigma prior spread of the point where the cell-plane-to-image map is a similarity
#: (the isocentre), per coordinate, as a share of the image's width: the principal point's
#: usual offset from the image's centre (a few %) and the tilt's shift of the isocentre
#: from it (f tan(theta/2): about 2 % of the width for a keystone of 3 % at f = width)
ISOCENTRE_SIGMA = 0.05
#: prior 1-sigma (px) of the lift of the floor points still seen, as an offset and as a
#: tilt across them: the pile's tail thins out over centimetres beyond its visible foot,
#: and even beyond the margins of :data:`pilevision.calibrate.detect.TAIL_MARGINS_CM` a
#: layer a fraction of a pixel thick lifts the edge
FLOOR_LIFT_PX = 0.5
#: the conformal constraint's tolerance (dimensionless): effectively exact
_CONFORMAL_EPS = 1e-6
#: a floor point counts when it is within this many sigma of the floor the model predicts
#: (the pile's surface near the floor is above it)
FLOOR_GATE_SIGMA = 4.0


def _conformal_residuals(H, q):
    """Two dimensionless residuals that are zero when ``H`` (cm -> px) is a similarity
    (with a reflection) at image point ``q``: the Jacobian there is proportional to
    ``H[:2, :2] - q H[2, :2]``; its columns of equal length and orthogonal."""
    M = H[:2, :2] - np.outer(q, H[2, :2])
    m1, m2 = M[:, 0], M[:, 1]
    n = float(m1 @ m1 + m2 @ m2)
    return np.array([(m1 @ m1 - m2 @ m2) / n, 2.0 * (m1 @ m2) / n])


def _corners(lines, vl, vr):
    """TL, TR from the line intersections; BL, BR on the wall lines at rows ``vl``, ``vr``
    (walls ``u = a + b v``)."""
    tl = _intersect(lines["left"], lines["top"])
    tr = _intersect(lines["right"], lines["top"])
    a, b = lines["left"]
    c, d = lines["right"]
    return np.array([tl, tr, (c + d * vr, vr), (a + b * vl, vl)])


def _solve(lines, w_cm, h_cm, q0, sig_q, floor, floor_sigma, start):
    """Least squares over (v_BL, v_BR, q, lift offset, lift tilt): the conformal constraint
    (effectively exact), the isocentre's prior, and the floor points' distances from the
    floor line less a lift (offset and tilt, each with the prior :data:`FLOOR_LIFT_PX`:
    the thin tail of the pile beside them). Returns ``(params, jac_whitened)``."""
    ft, fs = floor
    tm = float(ft.mean()) if ft.size else 0.0
    half = max(0.5 * float(np.ptp(ft)), 1.0) if ft.size else 1.0
    start = list(start) + [0.0, 0.0][:6 - len(start)]

    def res(p):
        vl, vr, qu, qv, d0, d1 = p
        c = _corners(lines, vl, vr)
        try:
            H = _homography(c, w_cm, h_cm)
        except np.linalg.LinAlgError:
            return np.full(4 + ft.size, 1e6)
        r = [_conformal_residuals(H, np.array([qu, qv])) / _CONFORMAL_EPS,
             (np.array([qu, qv]) - q0) / sig_q, np.array([d0, d1]) / FLOOR_LIFT_PX]
        if ft.size:
            (ub, vb), (ua, va) = c[3], c[2]        # BL, BR
            line_v = vb + (va - vb) * (ft - ub) / (ua - ub)
            lift = d0 + d1 * (ft - tm) / half
            r.append((fs - line_v + lift) / floor_sigma)
        return np.concatenate(r)

    sol = optimize.least_squares(res, start, method="lm", x_scale="jac", xtol=1e-12,
                                 ftol=1e-12, max_nfev=2000)
    return sol.x, sol.jac


def infer_bottom_corners(lines, covs, cell_cm, image_size, floor=None, floor_rms=math.nan,
                         floor_rho=0.0):
    """The bottom corners on the wall lines, with the covariance of all four corners.

    Parameters
    ----------
    lines : dict
        ``left``, ``right`` (``u = a + b v``) and ``top`` (``v = a + b u``) lines, in
        (undistorted) image px.
    covs : dict
        The same edges' ``(a, b)`` covariances (2x2).
    cell_cm : (float, float)
        The cell's inner width and height (cm), in that order.
    image_size : (int, int)
        (width, height) of the image.
    floor : (t, s) arrays, optional
        Floor-edge points still visible (``t`` the column, ``s`` the row), if any.
    floor_rms, floor_rho : float
        Their scatter about a line (px) and the lag-one correlation along the edge.

    Returns
    -------
    corners : ndarray (4, 2)
        TL, TR, BR, BL.
    cov : ndarray (8, 8)
        Covariance of the corners' coordinates (row-major: TL u, TL v, TR u, ...).
    n_floor : int
        Floor points used.
    """
    w_cm, h_cm = (float(v) for v in cell_cm)
    width, height = image_size
    q0 = np.array([0.5 * (width - 1), 0.5 * (height - 1)])
    sig_q = ISOCENTRE_SIGMA * width
    # start: the walls scaled as the top edge (a square-on camera)
    tl = np.array(_intersect(lines["left"], lines["top"]))
    tr = np.array(_intersect(lines["right"], lines["top"]))
    scale = float(np.hypot(*(tr - tl))) / w_cm
    vl0 = tl[1] + h_cm * scale / math.hypot(1.0, lines["left"][1])
    vr0 = tr[1] + h_cm * scale / math.hypot(1.0, lines["right"][1])
    empty = (np.zeros(0), np.zeros(0))
    p, _ = _solve(lines, w_cm, h_cm, q0, sig_q, empty, 1.0, [vl0, vr0, *q0, 0.0, 0.0])
    used = empty
    fsig = 1.0
    if floor is not None and np.size(floor[0]) >= 20 and math.isfinite(floor_rms):
        rho = min(max(float(floor_rho), 0.0), 0.95)
        # the points' errors are correlated along the edge: as many independent ones as
        # they amount to
        fsig = max(float(floor_rms), 0.05) * math.sqrt((1 + rho) / (1 - rho))
        ft, fs = (np.asarray(x, float) for x in floor)
        c = _corners(lines, p[0], p[1])
        (ub, vb), (ua, va) = c[3], c[2]
        pred = vb + (va - vb) * (ft - ub) / (ua - ub)
        sig_pred = _model_sigma(lines, covs, w_cm, h_cm, q0, sig_q, p)
        gate = np.abs(fs - pred) < FLOOR_GATE_SIGMA * math.hypot(sig_pred, fsig) + 1.0
        if gate.sum() >= 20:
            used = (ft[gate], fs[gate])
            p, _ = _solve(lines, w_cm, h_cm, q0, sig_q, used, fsig, p)
    cov = _corner_cov(lines, covs, w_cm, h_cm, q0, sig_q, used, fsig, p)
    return _corners(lines, p[0], p[1]), cov, int(used[0].size)


def _model_sigma(lines, covs, w_cm, h_cm, q0, sig_q, p):
    """The model-only floor's 1-sigma (px, the larger of the two bottom corners' v)."""
    empty = (np.zeros(0), np.zeros(0))
    cov = _corner_cov(lines, covs, w_cm, h_cm, q0, sig_q, empty, 1.0, p)
    return float(math.sqrt(max(cov[5, 5], cov[7, 7])))


def _corner_cov(lines, covs, w_cm, h_cm, q0, sig_q, floor, fsig, p):
    """Covariance (8x8) of the four corners: the fit's own (prior and floor points, from
    its whitened Jacobian) plus the edge lines' (each line's (a, b) covariance through
    numerical derivatives of the solution)."""
    sol, jac = _solve(lines, w_cm, h_cm, q0, sig_q, floor, fsig, p)
    cov_p = np.linalg.pinv(jac.T @ jac)[:2, :2]
    base = _corners(lines, sol[0], sol[1]).ravel()
    # d corners / d (v_BL, v_BR)
    J_v = np.zeros((8, 2))
    for k in range(2):
        dp = np.array(sol[:2], float)
        dp[k] += 1e-3
        J_v[:, k] = (_corners(lines, dp[0], dp[1]).ravel() - base) / 1e-3
    cov = J_v @ cov_p @ J_v.T
    for name in ("left", "right", "top"):
        C = np.asarray(covs.get(name, np.zeros((2, 2))), float)
        if not np.any(C):
            continue
        J = np.zeros((8, 2))
        for k in range(2):
            h = math.sqrt(max(C[k, k], 1e-18)) * 1e-2
            moved = dict(lines)
            ab = list(lines[name])
            ab[k] += h
            moved[name] = tuple(ab)
            s2, _ = _solve(moved, w_cm, h_cm, q0, sig_q, floor, fsig, sol)
            J[:, k] = (_corners(moved, s2[0], s2[1]).ravel() - base) / h
        cov += J @ C @ J.T
    return 0.5 * (cov + cov.T)
