"""Compiled loops of the fit: robust losses, the wedge's line, the Wright-omega shape
h(s) and its derivatives, the shape guess, and the Levenberg-Marquardt step's pieces (the
whole iteration compiled in one: :mod:`pilevision.fit._solver_kernels`).
"""

from __future__ import annotations

import math

import numpy as np

from .._numba import gauss_solve, jit, mad

LOSS_CODES = {"linear": 0, "soft_l1": 1, "huber": 2, "cauchy": 3}


@jit(inner=True)
def _loss1(code, z):
    """rho(z), rho'(z) and psi'(r) = rho' + 2 z rho'' of one point, z = (r/f)^2."""
    if code == 0:
        return z, 1.0, 1.0
    if code == 1:
        t = 1.0 + z
        st = math.sqrt(t)
        return 2.0 * (st - 1.0), 1.0 / st, 1.0 / (t * st)
    if code == 2:
        if z > 1.0:
            sz = math.sqrt(z)
            return 2.0 * sz - 1.0, 1.0 / sz, 0.0
        return z, 1.0, 1.0
    t = 1.0 + z  # cauchy
    return math.log1p(z), 1.0 / t, (1.0 - z) / (t * t)


# ----------------------------------------------------------------------------- the wedge
@jit(inner=True)
def _wedge_cost(x, h, h_m, f, code, beta, c, w_slope, beta_w, c_w):
    """Robust cost of the line ``h_m + beta x + c`` clipped at the floor, with the weights
    held from the line ``(beta_w, c_w)``: the residual of a point above that line's floor
    crossing carries the slope weight ``w_slope``, of one below it weight 1 (the general
    LM holds its weights through a trial step the same way)."""
    s = 0.0
    for i in range(x.size):
        m = h_m + beta * x[i] + c
        wi = w_slope if h_m + beta_w * x[i] + c_w > 0 else 1.0
        r = wi * (h[i] - max(m, 0.0))
        s += _loss1(code, (r / f) ** 2)[0]
    return 0.5 * f * f * s


@jit(inner=True)
def _wedge_polish(x, h, h_m, f, code, beta, c, max_iter, tol):
    """Levenberg-Marquardt on the wedge's two linear parameters ``(beta, c)``: the same
    cost, held per-point weights (slope weight above the floor, 1 where clipped), robust
    Hessian and stopping rules as the general LM of :mod:`pilevision.fit._lsq`. Returns
    ``(beta, c, cost, converged)``: the cost with the slope weight at ``beta``, as the
    general LM's state has it; not converged when no step lowers the cost before the
    damping runs out, or after ``max_iter`` steps."""
    w_slope = 1.0 / math.sqrt(1.0 + beta * beta)
    cost = _wedge_cost(x, h, h_m, f, code, beta, c, w_slope, beta, c)
    lam = 1e-3
    for _ in range(max_iter):
        gb = gc = a11 = a12 = a22 = 0.0
        for i in range(x.size):
            m = h_m + beta * x[i] + c
            if m > 0:   # clipped points carry no gradient
                r = w_slope * (h[i] - m)
                _, rho1, dpsi = _loss1(code, (r / f) ** 2)
                wg = rho1 * r * w_slope
                gb -= wg * x[i]
                gc -= wg
                hw = max(dpsi, 0.05 * rho1) * w_slope * w_slope
                a11 += hw * x[i] * x[i]
                a12 += hw * x[i]
                a22 += hw
        moved = False
        db = dc = 0.0
        while lam < 1e12:
            m11, m22 = a11 * (1 + lam), a22 * (1 + lam)
            det = m11 * m22 - a12 * a12
            if not det > 0:
                lam *= 10.0
                continue
            db = (-gb * m22 + gc * a12) / det
            dc = (-gc * m11 + gb * a12) / det
            pred = -(gb * db + gc * dc) - 0.5 * (a11 * db * db + 2 * a12 * db * dc
                                                  + a22 * dc * dc)
            if pred <= 1e-13 * cost:
                return beta, c, cost, True              # converged
            trial = _wedge_cost(x, h, h_m, f, code, beta + db, c + dc, w_slope, beta, c)
            if math.isfinite(trial) and trial <= cost:
                beta, c = beta + db, c + dc
                w_slope = 1.0 / math.sqrt(1.0 + beta * beta)   # fresh weights here
                cost = _wedge_cost(x, h, h_m, f, code, beta, c, w_slope, beta, c)
                lam = max(lam / 5.0, 1e-12)
                moved = True
                break
            lam *= 4.0
        if not moved:
            return beta, c, cost, False
        if abs(db) <= tol * (1 + abs(beta)) and abs(dc) <= tol * (1 + abs(c)):
            return beta, c, cost, True
    return beta, c, cost, False


@jit(warm=lambda: [(_x(), _x(), 1.0, 0.1, 1, 3)])
def wedge_line(x, h, h_m, f, code, n_iter):
    """The robust wedge ``h = max(h_m + beta x + c, 0)`` on one flank's points.

    A few passes of iteratively reweighted linear least squares (the loss's weights,
    clipped points weight 0) from the plain line, then :func:`_wedge_polish` to the
    optimum. Returns ``(ok, beta, c, cost, converged)`` (the polish's cost and verdict).
    """
    n = x.size
    w = np.ones(n)
    beta = c = math.nan
    for _ in range(n_iter):
        # weighted normal equations of h - h_m = beta x + c (2 x 2, closed form)
        sw = sx = sy = sxx = sxy = 0.0
        for i in range(n):
            y = h[i] - h_m
            sw += w[i]
            sx += w[i] * x[i]
            sy += w[i] * y
            sxx += w[i] * x[i] * x[i]
            sxy += w[i] * x[i] * y
        det = sw * sxx - sx * sx
        if not det > 0:
            return False, math.nan, math.nan, math.nan, False
        b_new, c_new = (sw * sxy - sx * sy) / det, (sxx * sy - sx * sxy) / det
        done = abs(b_new - beta) <= 1e-10 * (1 + abs(b_new))
        beta, c = b_new, c_new
        if done:
            break
        w_slope = 1.0 / math.sqrt(1.0 + beta * beta)
        any_w = False
        for i in range(n):
            m = h_m + beta * x[i] + c
            if m > 0:
                r = (h[i] - m) * w_slope
                w[i] = _loss1(code, (r / f) ** 2)[1]
                any_w = any_w or w[i] > 0
            else:
                w[i] = 0.0
        if not any_w:
            return False, math.nan, math.nan, math.nan, False
    beta, c, cost, converged = _wedge_polish(x, h, h_m, f, code, beta, c, 40, 1e-10)
    return True, beta, c, cost, converged


# ----------------------------------------------------------------------------- the curve
@jit(warm=lambda: [(_x(), _x())])
def omega_refine(z, w0):
    """Wright omega of ``z`` from a nearby positive estimate ``w0``: one or two steps of
    Fritsch's iteration (error after a step ~0.02 x the step's size to the fourth power),
    accepted once a step changes every ``w`` by less than 1e-4 relative, i.e. to machine
    precision. Returns ``(ok, w)``; not ok when the estimate is not near enough."""
    w = w0.copy()
    for _ in range(2):
        change = -math.inf if z.size else 0.0   # the largest relative change
        for i in range(z.size):
            wi = w[i]
            r = z[i] - wi - np.log(wi)
            w1 = 1.0 + wi
            q = 2.0 * w1 * (w1 + (2.0 / 3.0) * r)
            dw = wi * (r / w1) * ((q - r) / (q - 2.0 * r))
            w[i] = wi + dw
            c = abs(dw) / w[i]
            if math.isnan(c):
                return False, w
            change = max(change, c)
        if not (math.isfinite(change) and change >= 0.0):
            return False, w
        if change < 1e-4:
            return True, w
    return False, w


@jit(warm=lambda: [(_x(), _x(), _x(), 0.1, 0.1, 1.0)])
def omega_derivatives(s, z, w, lnq, a, t_r):
    """The curve ``h = a w`` and its derivatives (see :func:`pilevision.fit.models.h_derivatives`)
    from omega ``w`` at ``z = ln(h_m/a) + (h_m - s t_r)/a``, ``lnq = ln(h_m/a)``."""
    n = s.size
    h, dh_ds, dh_dt, dh_da = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        g = w[i] / (w[i] + 1.0)
        h[i] = a * w[i]
        dh_ds[i] = -t_r * g
        dh_dt[i] = -s[i] * g
        # ln(h_m/h) = ln(h_m/a) - ln(omega) and ln(omega) = z - omega: stable in the tail
        dh_da[i] = (lnq - (z[i] - w[i])) * g
    return h, dh_ds, dh_dt, dh_da


@jit(warm=lambda: [(_i8(8), _x(), _x(), _x(), _x(), _x(), _x(), 1)])
def assemble(seg_a, d_a, h_a, h, dh_ds, dh_dt, dh_da, K):
    """Jacobian rows ``[dh/dx_p per flank .., dh/dt_r, dh/da]`` (signs of the residual
    ``h_data - h``), the residuals and the slopes ``dh/dx`` of the active points."""
    n = h.size
    J = np.zeros((n, K + 2))
    dh = np.empty(n)
    m = np.empty(n)
    for i in range(n):
        m[i] = d_a[i] * dh_ds[i]
        J[i, seg_a[i]] = m[i]
        J[i, K] = -dh_dt[i]
        J[i, K + 1] = -dh_da[i]
        dh[i] = h_a[i] - h[i]
    return J, dh, m


@jit(warm=lambda: [(_x(), np.ones((8, 3)), _x(), _x(), False, True, 1, 0.1)])
def weigh(dh, J0, m, wts, fresh, orth, code, f):
    """Slope-weighted residuals and Jacobian, the loss's weights and the cost.

    ``fresh``: slope weights ``1/sqrt(1 + m^2)`` from the slopes ``m`` (else ``wts`` are
    kept); vertical residuals (``orth`` False) take unit weights. Returns
    ``(r, J, wts, rho', psi', cost)``.
    """
    n = dh.size
    if fresh:
        wts = np.ones(n)
        if orth:
            for i in range(n):
                wts[i] = 1.0 / math.sqrt(1.0 + m[i] * m[i])
    r = np.empty(n)
    J = J0.copy() if orth else J0
    rho1, dpsi = np.empty(n), np.empty(n)
    s = 0.0
    for i in range(n):
        wi = wts[i] if orth else 1.0
        r[i] = wi * dh[i]
        if orth:
            for j in range(J.shape[1]):
                J[i, j] *= wi
        rho, rho1[i], dpsi[i] = _loss1(code, (r[i] / f) ** 2)
        s += rho
    return r, J, wts, rho1, dpsi, 0.5 * f * f * s


@jit(warm=lambda: [(np.ones((8, 2)) + np.ones((8, 2)) * _x()[:, None], _x(), _x(), math.nan, True)])
def shape_irls(A, y, inv_h, inv_t_fixed, tail):
    """The two weighted passes of :func:`pilevision.fit.models.guess_shape` (see there): linear
    least squares of ``y`` on the columns of ``A``, then Tukey's biweight on the x
    residuals scaled by ``1/(1/t_r + (a/t_r)/h)``, ``1/t_r`` from the pass (``coef[1]``) or
    ``inv_t_fixed`` when not NaN. Returns ``(ok, coef)``: not ok when the first pass is
    singular; when the reweighted pass is (the biweight dropped too many points), the first
    pass's coefficients."""
    n, p = A.shape
    wt = np.ones(n)
    coef = np.zeros(p)
    z = np.empty(n)
    nw = np.empty(n)
    for it in range(2):
        AtA = np.zeros((p, p))
        Aty = np.zeros(p)
        for i in range(n):
            w2 = wt[i] * wt[i]
            for a in range(p):
                Aty[a] += A[i, a] * w2 * y[i]
                for b in range(p):
                    AtA[a, b] += A[i, a] * A[i, b] * w2
        ok, new = gauss_solve(AtA, Aty, 0.0)
        if not ok:
            # the biweight left too few points to determine the shape: the previous pass's
            # solution stands (none on the first, unweighted pass)
            return it > 0, coef
        coef = new
        inv_t = coef[1] if math.isnan(inv_t_fixed) else inv_t_fixed
        a_t = max(coef[p - 1], 0.0) if tail else 0.0
        for i in range(n):
            res = y[i]
            for a in range(p):
                res -= A[i, a] * coef[a]
            nw[i] = 1.0 / max(inv_t + a_t * inv_h[i], 1e-12) if inv_t > 0 else 1.0
            z[i] = res * nw[i]
        scale = 1.4826 * mad(z)
        if not scale > 0:
            break
        for i in range(n):
            u = z[i] / (6.0 * scale)
            wt[i] = nw[i] * max(1.0 - u * u, 0.0)
    return True, coef


@jit(warm=lambda: [(np.ones((8, 3)), np.ones(3, np.bool_), _x(), _x(), _x(), _x(), _x(), 0.5, 2.0,
                    np.ones(8, np.bool_), False)])
def edge_shift(J, free, wts, dpsi, rho1, h_a, dh, a, h_m, tailed_a, has_tailed):
    """First-order shift of the fit's free parameters per unit height systematic
    (:func:`pilevision.fit._core._add_edge_systematic`): ``A^-1 J^T (hw dr)`` with ``A = J^T hw J``
    (free columns of ``J``), ``hw = max(psi', 0.05 rho')`` and ``dr = wts (1 - dh/dh_m)``,
    ``dh/dh_m = (1 + a/h_m) h/(h + a)`` at the model heights ``h = h_a - dh`` (1 on a
    straight flank, or for ``a = 0``). Returns ``(ok, step)`` (not ok when singular)."""
    n = J.shape[0]
    idx = np.flatnonzero(free)
    k = idx.size
    A = np.zeros((k, k))
    b = np.zeros(k)
    for i in range(n):
        g = 1.0
        if a > 0 and not (has_tailed and not tailed_a[i]):
            h_model = h_a[i] - dh[i]
            g = (1.0 + a / h_m) * h_model / (h_model + a)
        dr = wts[i] * (1.0 - g)
        hw = max(dpsi[i], 0.05 * rho1[i])
        for q in range(k):
            jq = J[i, idx[q]]
            b[q] += jq * hw * dr
            for r in range(k):
                A[q, r] += jq * hw * J[i, idx[r]]
    return gauss_solve(A, b, 0.0)


@jit(warm=lambda: [(_x(), 3.0 - _x(), 3.0, 1.0, 1.0, False, True, 0.0),
                     (_x(), 3.0 - _x(), 3.0, -1.0, 1.0, True, False, 0.0)])
def shape_guess(x, h, h_m, direction, t_r, has_t, tail, h_min):
    """:func:`pilevision.fit.models.guess_shape` (see there) in one pass: the finite points above
    ``h_min`` (at most ~800: every ``n // 400``-th of more), the columns of the integrated
    form and :func:`shape_irls`. Returns ``(x_p, t_r, a)``, NaN where undetermined."""
    nan = math.nan
    lo = max(h_min, 0.0)
    n = 0
    for i in range(x.size):
        if math.isfinite(x[i]) and math.isfinite(h[i]) and h[i] > lo:
            n += 1
    every = n // 400 if n > 800 else 1
    m = (n + every - 1) // every
    if m < 3 or not h_m > 0 or (has_t and not t_r > 0):
        return nan, nan, nan
    p = 1 + (0 if has_t else 1) + (1 if tail else 0)
    A = np.empty((m, p))
    y = np.empty(m)
    inv_h = np.empty(m)
    k = 0
    q = 0
    for i in range(x.size):
        if not (math.isfinite(x[i]) and math.isfinite(h[i]) and h[i] > lo):
            continue
        if q % every == 0:
            hi = h[i]
            yi = direction * x[i]
            A[k, 0] = 1.0
            c = 1
            if has_t:
                yi = yi - (h_m - hi) / t_r
            else:
                A[k, 1] = h_m - hi
                c = 2
            if tail:
                A[k, c] = math.log(h_m / hi)
            y[k] = yi
            inv_h[k] = 1.0 / hi
            k += 1
        q += 1
    ok, coef = shape_irls(A, y, inv_h, 1.0 / t_r if has_t else nan, tail)
    if not ok:
        return nan, nan, nan
    for j in range(p):
        if not math.isfinite(coef[j]):
            return nan, nan, nan
    x_p = direction * coef[0]
    if not has_t:
        if not coef[1] > 0:
            return nan, nan, nan
        t_r = 1.0 / coef[1]
    a = max(coef[p - 1] * t_r, 0.0) if tail else 0.0
    return x_p, t_r, a


# ----------------------------------------------------------------------------- the LM
@jit(warm=lambda: [(np.ones((8, 3)), _x(), _x(), _x(), np.ones(3, np.bool_))])
def normal_equations(J, r, rho1, dpsi, free):
    """Gradient ``J_f^T (rho' r)`` and robust Gauss-Newton Hessian
    ``J_f^T diag(max(psi', 0.05 rho')) J_f`` over the free columns ``J_f`` (psi' floored to
    stay positive definite)."""
    idx = np.flatnonzero(free)
    k = idx.size
    g = np.zeros(k)
    A = np.zeros((k, k))
    for i in range(J.shape[0]):
        wr = r[i] * rho1[i]
        floor = 0.05 * rho1[i]
        hw = floor if dpsi[i] < floor else dpsi[i]
        for a in range(k):
            ja = J[i, idx[a]]
            g[a] += ja * wr
            for b in range(a, k):
                A[a, b] += ja * hw * J[i, idx[b]]
    for a in range(k):
        for b in range(a):
            A[a, b] = A[b, a]
    return g, A


@jit(warm=lambda: [_lm_trial_args()])
def lm_trial(A, g, lam, p, free, lo, hi):
    """One damped step of the projected LM from ``p``: solve ``(A + lam diag A) dp = -g``
    over the free parameters; a parameter at its bound that the step pushes outwards is
    held there and the rest solved again; the trial is clipped to the bounds.

    Returns ``(ok, trial, pred)``, ``pred`` the quadratic model's predicted reduction of
    the cost; not ok when the system is singular (raise the damping).
    """
    idx = np.flatnonzero(free)
    k = idx.size
    ok, step = gauss_solve(A, -g, lam)
    if not ok:
        return False, p.copy(), 0.0
    trial = p.copy()
    for a in range(k):
        trial[idx[a]] += step[a]
    keep = np.ones(k, np.bool_)
    n_keep = k
    for a in range(k):
        q = idx[a]
        if (trial[q] <= lo[q] and p[q] <= lo[q]) or (trial[q] >= hi[q] and p[q] >= hi[q]):
            keep[a] = False
            n_keep -= 1
    if n_keep < k:
        kept = np.flatnonzero(keep)
        As = np.empty((n_keep, n_keep))
        gs = np.empty(n_keep)
        for a in range(n_keep):
            gs[a] = -g[kept[a]]
            for b in range(n_keep):
                As[a, b] = A[kept[a], kept[b]]
        ok, sub = gauss_solve(As, gs, lam)
        if not ok:
            return False, p.copy(), 0.0
        trial = p.copy()
        for a in range(n_keep):
            trial[idx[kept[a]]] += sub[a]
    for q in range(p.size):
        trial[q] = min(max(trial[q], lo[q]), hi[q])
    dpf = np.empty(k)
    for a in range(k):
        dpf[a] = trial[idx[a]] - p[idx[a]]
    pred = 0.0
    for a in range(k):
        quad = 0.0
        for b in range(k):
            quad += A[a, b] * dpf[b]
        pred -= g[a] * dpf[a] + 0.5 * dpf[a] * quad
    return True, trial, pred


@jit
def omega1(z):
    """Wright omega of a real ``z`` (the ``w > 0`` with ``w + ln w = z``) from a series or
    asymptotic start (Lawrence, Corless & Jeffrey 2012, the real regions) and Fritsch's
    iteration to machine precision; ``exp(z)`` itself below z = -700 (it underflows there
    and ``w`` equals it to the last bit)."""
    if not math.isfinite(z):
        return z if z > 0 else (0.0 if z < 0 else math.nan)
    if z < -700.0:
        return math.exp(z)
    if z < -2.0:
        e = math.exp(z)
        w = e * (1.0 - e * (1.0 - 1.5 * e))
    elif z <= 1.0:
        d = z - 1.0
        w = 1.0 + d * (0.5 + d * (1.0 / 16.0 + d * (-1.0 / 192.0 + d * (
            -1.0 / 3072.0 + d * (13.0 / 61440.0)))))
    else:
        lz = math.log(z)
        w = z - lz + lz / z + lz * (lz - 2.0) / (2.0 * z) / z    # (z * z overflows)
        if z > 1e100:       # exact to the last bit already; the iteration's squares overflow
            return w
    for _ in range(6):
        r = z - w - math.log(w)
        w1 = 1.0 + w
        q = 2.0 * w1 * (w1 + (2.0 / 3.0) * r)
        dw = w * (r / w1) * ((q - r) / (q - 2.0 * r))
        w += dw
        if abs(dw) <= 1e-16 * w:
            break
    return w


@jit(warm=lambda: [(_x(),)])
def omega_array(z):
    """:func:`omega1` of each value of a 1-D ``z``."""
    out = np.empty(z.size)
    for i in range(z.size):
        out[i] = omega1(z[i])
    return out


def _x():
    return np.linspace(1.0, 2.0, 8)


def _i8(n):
    return np.zeros(n, np.int64)


def _lm_trial_args():
    x, free = _x(), np.ones(3, np.bool_)
    g, A = normal_equations(np.ones((8, 3)), x, x, x, free)
    return (A + np.eye(3), g, 1e-3, x[:3], free, x[:3] - 1.0, x[:3] + 1.0)
