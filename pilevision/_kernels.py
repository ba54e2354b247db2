"""Compiled inner loops of the per-frame stages (numba; private to :mod:`pilevision._lsq`,
:mod:`pilevision.fit`, :mod:`pilevision.models`, :mod:`pilevision.profile`,
:mod:`pilevision.segment` and :mod:`pilevision._stats`).

Their cost was per-call overhead, not arithmetic: a few hundred to a few thousand values
per call, and every numpy operation on them costs microseconds whatever it computes. These
loops do in one call what took a dozen numpy operations each; they are the only
implementation of what they compute (the numpy callers hand them contiguous arrays and
read back arrays). Compiled on first use and cached beside the module (``cache=True``), so
a new install compiles once (about 55 s here) and later processes load the machine code;
:func:`warm` loads them all (the process executor's fork server calls it).

``error_model="numpy"``: a division by zero gives inf or NaN, as numpy's does, instead of
raising. Set ``NUMBA_DISABLE_JIT=1`` to run them as plain Python (slow; for debugging).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LOSS_CODES = {"linear": 0, "soft_l1": 1, "huber": 2, "cauchy": 3}

_jit = njit(cache=True, error_model="numpy")


@_jit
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


@_jit
def loss_arrays(code, z):
    """:func:`_loss1` over an array: (rho, rho', psi')."""
    n = z.size
    rho, r1, dpsi = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        rho[i], r1[i], dpsi[i] = _loss1(code, z[i])
    return rho, r1, dpsi


# ----------------------------------------------------------------------------- the wedge
@_jit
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


@_jit
def _wedge_polish(x, h, h_m, f, code, beta, c, max_iter, tol):
    """Levenberg-Marquardt on the wedge's two linear parameters ``(beta, c)``: the same
    cost, held per-point weights (slope weight above the floor, 1 where clipped), robust
    Hessian and stopping rules as the general LM of :mod:`pilevision._lsq`. Returns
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
                _, r1, dpsi = _loss1(code, (r / f) ** 2)
                wg = r1 * r * w_slope
                gb -= wg * x[i]
                gc -= wg
                hw = max(dpsi, 0.05 * r1) * w_slope * w_slope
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


@_jit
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
@_jit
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


@_jit
def omega_derivatives(s, z, w, lnq, a, t_r):
    """The curve ``h = a w`` and its derivatives (see :func:`pilevision.models.h_derivatives`)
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


@_jit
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


@_jit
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
    r1, dpsi = np.empty(n), np.empty(n)
    s = 0.0
    for i in range(n):
        wi = wts[i] if orth else 1.0
        r[i] = wi * dh[i]
        if orth:
            for j in range(J.shape[1]):
                J[i, j] *= wi
        rho, r1[i], dpsi[i] = _loss1(code, (r[i] / f) ** 2)
        s += rho
    return r, J, wts, r1, dpsi, 0.5 * f * f * s


# ----------------------------------------------------------------------------- linear algebra
@_jit
def gauss_solve(A, b, damping):
    """Solve ``(A + damping diag(A)) x = b`` (k <= 16 or so) by Gaussian elimination with
    partial pivoting. Returns ``(ok, x)``; not ok when singular or not finite."""
    k = b.size
    M = np.empty((k, k + 1))
    for i in range(k):
        for j in range(k):
            M[i, j] = A[i, j]
        M[i, k] = b[i]
        if damping != 0.0:
            M[i, i] += damping * (M[i, i] + 1e-300)
    for c in range(k):
        piv, best = c, abs(M[c, c])
        for r in range(c + 1, k):
            v = abs(M[r, c])
            if v > best:
                piv, best = r, v
        if best == 0.0 or not math.isfinite(best):
            return False, np.zeros(k)
        if piv != c:
            for j in range(k + 1):
                tmp = M[c, j]
                M[c, j] = M[piv, j]
                M[piv, j] = tmp
        for r in range(c + 1, k):
            f = M[r, c] / M[c, c]
            if f != 0.0:
                for j in range(c, k + 1):
                    M[r, j] -= f * M[c, j]
    x = np.zeros(k)
    for i in range(k - 1, -1, -1):
        acc = M[i, k]
        for j in range(i + 1, k):
            acc -= M[i, j] * x[j]
        x[i] = acc / M[i, i]
        if not math.isfinite(x[i]):
            return False, x
    return True, x




@_jit
def shape_irls(A, y, inv_h, inv_t_fixed, tail):
    """The two weighted passes of :func:`pilevision.models.guess_shape` (see there): linear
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

@_jit
def edge_shift(J, free, wts, dpsi, rho1, h_act, dh, a, h_m, tailed_act, has_tailed):
    """First-order shift of the fit's free parameters per unit height systematic
    (:func:`pilevision.fit._add_edge_systematic`): ``A^-1 J^T (w dr)`` with ``A = J^T w J``
    (free columns of ``J``), ``w = max(psi', 0.05 rho')`` and ``dr = wts (1 - dh/dh_m)``,
    ``dh/dh_m = (1 + a/h_m) h/(h + a)`` at the model heights ``h = h_act - dh`` (1 on a
    straight flank, or for ``a = 0``). Returns ``(ok, step)`` (not ok when singular)."""
    n = J.shape[0]
    idx = np.flatnonzero(free)
    k = idx.size
    A = np.zeros((k, k))
    b = np.zeros(k)
    for i in range(n):
        g = 1.0
        if a > 0 and not (has_tailed and not tailed_act[i]):
            hm = h_act[i] - dh[i]
            g = (1.0 + a / h_m) * hm / (hm + a)
        dr = wts[i] * (1.0 - g)
        w = max(dpsi[i], 0.05 * rho1[i])
        for q in range(k):
            jq = J[i, idx[q]]
            b[q] += jq * w * dr
            for r in range(k):
                A[q, r] += jq * w * J[i, idx[r]]
    return gauss_solve(A, b, 0.0)


@_jit
def shape_guess(x, h, h_m, direction, t_r, has_t, tail, h_min):
    """:func:`pilevision.models.guess_shape` (see there) in one pass: the finite points above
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
@_jit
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


@_jit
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


@_jit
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


@_jit
def omega_array(z):
    """:func:`omega1` of each value of a 1-D ``z``."""
    out = np.empty(z.size)
    for i in range(z.size):
        out[i] = omega1(z[i])
    return out


@_jit
def _lm_active(x, seg, dpt, K, h_m, tail, tailed, has_tailed, h_cut, p):
    """:meth:`pilevision._lsq._Problem.active` without a fixed set."""
    n = x.size
    out = np.empty(n, np.int64)
    if h_cut >= h_m:
        return out[:0]
    a = p[K + 1] if tail else 0.0
    s_cut = (h_m - h_cut) / p[K]
    s_tail = s_cut
    if a > 0:
        s_tail = s_cut + a / p[K] * math.log(h_m / h_cut)
        if not has_tailed:
            s_cut = s_tail
    k = 0
    for i in range(n):
        s = dpt[i] * (x[i] - p[seg[i]])
        lim = s_tail if (a > 0 and has_tailed and tailed[i]) else s_cut
        if s <= lim:
            out[k] = i
            k += 1
    return out[:k]


@_jit
def _lm_curve(x, h_obs, seg, dpt, K, h_m, tail, tailed, has_tailed, clip, p, act,
              w_prev, warm):
    """The curve and its Jacobian on the points ``act`` at ``p``
    (:meth:`pilevision._lsq._Problem.state` before the weights): ``(J0, dh, m, w, has_w)``,
    ``w`` omega there (warm-started from ``w_prev`` when ``warm``)."""
    n = act.size
    t = p[K]
    a = p[K + 1] if tail else 0.0
    sa = np.empty(n)
    seg_a = np.empty(n, np.int64)
    d_a = np.empty(n)
    h_a = np.empty(n)
    for j in range(n):
        i = act[j]
        seg_a[j] = seg[i]
        d_a[j] = dpt[i]
        h_a[j] = h_obs[i]
        sa[j] = dpt[i] * (x[i] - p[seg[i]])
    has_w = False
    w = np.empty(0)
    if a > 0:
        lnq = math.log(h_m / a)
        z = np.empty(n)
        for j in range(n):
            z[j] = lnq + (h_m - sa[j] * t) / a
        ok = False
        if warm and w_prev.size == n:
            ok, w = omega_refine(z, w_prev)
        if not ok:
            w = np.empty(n)
            for j in range(n):
                w[j] = omega1(z[j])
        has_w = True
        h, dh_ds, dh_dt, dh_da = omega_derivatives(sa, z, w, lnq, a, t)
        if has_tailed:
            for j in range(n):
                if not tailed[act[j]]:
                    h[j] = h_m - t * sa[j]
                    dh_ds[j] = -t
                    dh_dt[j] = -sa[j]
                    dh_da[j] = 0.0
    else:
        h, dh_ds, dh_dt, dh_da = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        for j in range(n):
            h[j] = h_m - t * sa[j]
            dh_ds[j] = -t
            dh_dt[j] = -sa[j]
            dh_da[j] = math.log(h_m / h[j]) if (tail and h[j] > 0) else 0.0
    if clip:
        for j in range(n):
            if h[j] < 0:
                h[j] = 0.0
                dh_ds[j] = 0.0
                dh_dt[j] = 0.0
                dh_da[j] = 0.0
    J0, dh, m = assemble(seg_a, d_a, h_a, h, dh_ds, dh_dt, dh_da, K)
    return J0, dh, m, w, has_w


@_jit
def lm_solve(x, h_obs, seg, dpt, K, h_m, tail, tailed, has_tailed, fixed, has_fixed,
             clip, h_cut, orth, code, f, p0, free, lo, hi, max_iter, xtol, ftol,
             w_init, warm_init, lam0, lam_down, lam_up):
    """:func:`pilevision._lsq._lm` in one call (see there for the iteration): the projected,
    iteratively reweighted Levenberg-Marquardt of the flank fit.

    Returns ``(p, act, J0, dh, m, r, J, wts, rho1, dpsi, cost, iterations, converged,
    w, w_current)``: the state at ``p`` and omega of the last evaluation (``w_current``:
    on the final ``act``)."""
    p = p0.copy()
    no_w = np.empty(0)
    act = fixed if has_fixed else _lm_active(x, seg, dpt, K, h_m, tail, tailed,
                                              has_tailed, h_cut, p)
    J0, dh, m, w, has_w = _lm_curve(x, h_obs, seg, dpt, K, h_m, tail, tailed, has_tailed,
                                    clip, p, act, w_init, warm_init)
    w_cache = w if has_w else w_init
    w_ok = has_w or warm_init          # w_cache belongs to act
    r, J, wts, rho1, dpsi, cost = weigh(dh, J0, m, no_w, True, orth, code, f)
    lam = lam0
    it = 0
    converged = False
    for it in range(1, max_iter + 1):
        if act.size < 2:
            break
        g, A = normal_equations(J, r, rho1, dpsi, free)
        accepted = False
        while lam < 1e12:
            ok, trial, pred = lm_trial(A, g, lam, p, free, lo, hi)
            if not ok:
                lam *= 10.0
                continue
            if 0.0 <= pred <= ftol * cost:
                converged = True
                accepted = True
                break
            cJ0, cdh, cm, cw, chas = _lm_curve(x, h_obs, seg, dpt, K, h_m, tail, tailed,
                                               has_tailed, clip, trial, act, w_cache, w_ok)
            if chas:
                w_cache = cw
                w_ok = True
            cr, cJ, cwts, crho1, cdpsi, ccost = weigh(cdh, cJ0, cm, wts, False, orth, code, f)
            if math.isfinite(ccost) and ccost <= cost:
                accepted = True
                small = True
                for q in range(p.size):
                    if abs(trial[q] - p[q]) > xtol * (abs(trial[q]) + xtol):
                        small = False
                dcost = cost - ccost
                p = trial
                if has_fixed or it >= 12:
                    same = True
                    new_act = act
                else:
                    new_act = _lm_active(x, seg, dpt, K, h_m, tail, tailed, has_tailed,
                                         h_cut, p)
                    same = new_act.size == act.size
                    if same:
                        for j in range(act.size):
                            if new_act[j] != act[j]:
                                same = False
                                break
                if same:
                    J0, dh, m = cJ0, cdh, cm
                    r, J, wts, rho1, dpsi, cost = weigh(cdh, cJ0, cm, no_w, True, orth,
                                                        code, f)
                else:
                    act = new_act
                    J0, dh, m, w, has_w = _lm_curve(x, h_obs, seg, dpt, K, h_m, tail,
                                                    tailed, has_tailed, clip, p, act,
                                                    no_w, False)
                    if has_w:
                        w_cache = w
                    w_ok = has_w
                    r, J, wts, rho1, dpsi, cost = weigh(dh, J0, m, no_w, True, orth, code,
                                                        f)
                lam = max(lam / lam_down, 1e-12)
                converged = (small or dcost <= ftol * ccost) and same
                break
            tiny = True
            for q in range(p.size):
                if abs(trial[q] - p[q]) > xtol * (abs(p[q]) + xtol):
                    tiny = False
            if 0.0 <= pred <= ftol * cost or tiny:
                converged = True
                break
            lam *= lam_up
        if not accepted or converged:
            if not converged and not accepted:
                gn = 0.0
                for q in range(g.size):
                    gn += g[q] * g[q]
                converged = math.sqrt(gn) <= 1e-8 * (1.0 + cost)
            break
    return (p, act, J0, dh, m, r, J, wts, rho1, dpsi, cost, it, converged, w_cache, w_ok)

@_jit
def sandwich_cov(J_all, r, rho1, dpsi, free, xa, sa, K):
    """:func:`pilevision._lsq._sandwich_py` in one call: ``(ok, C)``, the robust sandwich
    covariance of the free parameters with the residuals' correlation along each flank
    (``xa``, ``sa``: the active points' x and flank index)."""
    idx = np.flatnonzero(free)
    k = idx.size
    n = r.size
    C = np.zeros((k, k))
    if n <= k:
        return False, C
    J = np.empty((n, k))
    for i in range(n):
        for a in range(k):
            J[i, a] = J_all[i, idx[a]]
    A = np.zeros((k, k))
    for i in range(n):
        for a in range(k):
            ja = J[i, a] * dpsi[i]
            for b in range(k):
                A[a, b] += ja * J[i, b]
    psi = np.empty(n)
    for i in range(n):
        psi[i] = rho1[i] * r[i]
    ordered = K == 1
    if ordered:
        for i in range(1, n):
            if xa[i] < xa[i - 1]:
                ordered = False
                break
    if not ordered:       # along each flank: by flank, then x (stable, as np.lexsort)
        o1 = np.argsort(xa, kind="mergesort")
        o2 = np.argsort(sa[o1], kind="mergesort")
        order = o1[o2]
        Js = np.empty((n, k))
        ps = np.empty(n)
        ss = np.empty(n, np.int64)
        for i in range(n):
            Js[i] = J[order[i]]
            ps[i] = psi[order[i]]
            ss[i] = sa[order[i]]
        J, psi, s_sorted = Js, ps, ss
    else:
        s_sorted = sa
    n_runs = 1
    for i in range(1, n):
        if s_sorted[i] != s_sorted[i - 1]:
            n_runs += 1
    starts = np.empty(n_runs, np.int64)
    stops = np.empty(n_runs, np.int64)
    starts[0] = 0
    q = 0
    for i in range(1, n):
        if s_sorted[i] != s_sorted[i - 1]:
            stops[q] = i
            q += 1
            starts[q] = i
    stops[n_runs - 1] = n
    maxlag = max(2, min(200, n // 8))
    rho, delta = noise_correlation(residual_acf(psi, starts, stops, maxlag), n, k)
    B = np.zeros((k, k))
    s2 = 0.0
    for i in range(n):
        s2 += psi[i] * psi[i]
        for a in range(k):
            ga = J[i, a] * psi[i]
            for b in range(k):
                B[a, b] += ga * J[i, b] * psi[i]
    s2 /= n
    L = lagged_meat(J, starts, stops, rho)
    for a in range(k):
        for b in range(k):
            B[a, b] = (B[a, b] + s2 * L[a, b]) / (1.0 - delta)
    for a in range(k):
        for b in range(k):
            if not math.isfinite(A[a, b]):
                return False, C
    ev = np.abs(np.linalg.eigvalsh(A))
    if not (ev.min() > 0 and ev.max() <= 1e13 * ev.min()):
        return False, C
    Ai = np.linalg.inv(A)
    C = Ai @ B @ Ai
    for a in range(k):
        if not C[a, a] >= 0:
            return False, C
        for b in range(k):
            if not math.isfinite(C[a, b]):
                return False, C
    return True, C


@_jit
def backlight_model(img, inner, lit_above, lo, hi, block, py, px, prow, pcol):
    """The segmentation's smooth backlight (:func:`pilevision.segment._fit_backlight`) in
    one pass: a tensor-product polynomial (``py``/``px``: its basis at the block centres,
    ``prow``/``pcol`` on the full grid) fitted by least squares to the means of the pixels
    of ``inner`` brighter than ``lit_above`` over ``block x block`` blocks at least 80 %
    such pixels. Returns ``(status, model, img / model)``, the model clipped to
    ``[lo, hi]``; status 1: too few blocks, 2: singular."""
    rows, cols = img.shape
    rb, cb = py.shape[0], px.shape[0]
    d = py.shape[1]
    sw = np.zeros((rb, cb))
    sv = np.zeros((rb, cb))
    n_c = cb * block
    cw = np.empty(n_c)
    cv = np.empty(n_c)
    for br in range(rb):
        cw[:] = 0.0
        cv[:] = 0.0
        for r in range(br * block, (br + 1) * block):   # contiguous along the row
            ir, mr = img[r], inner[r]
            for c in range(n_c):            # (no branch on the pixel: the loop vectorises)
                v = ir[c]
                use = mr[c] & (v > lit_above)
                cw[c] += use
                cv[c] += v if use else np.float32(0.0)
        for bc in range(cb):
            for c in range(bc * block, (bc + 1) * block):
                sw[br, bc] += cw[c]
                sv[br, bc] += cv[c]
    need = 0.8 * block * block
    n_used = 0
    dd = d * d
    AtA = np.zeros((dd, dd))
    Aty = np.zeros(dd)
    Mc = np.zeros((d, d))
    yc = np.zeros(d)
    for br in range(rb):
        # the row's sums over its used blocks, then its share of the normal equations:
        # (py_r py_r^T) (x) sum_c (px_c px_c^T), and py_r (x) sum_c y px_c
        Mc[:] = 0.0
        yc[:] = 0.0
        for bc in range(cb):
            if sw[br, bc] > need:
                n_used += 1
                y = sv[br, bc] / sw[br, bc]
                for k in range(d):
                    pk = px[bc, k]
                    yc[k] += y * pk
                    for l in range(d):
                        Mc[k, l] += pk * px[bc, l]
        for i in range(d):
            pi = py[br, i]
            for k in range(d):
                Aty[i * d + k] += pi * yc[k]
            for j in range(d):
                pij = pi * py[br, j]
                for k in range(d):
                    for l in range(d):
                        AtA[i * d + k, j * d + l] += pij * Mc[k, l]
    out = np.empty((rows, cols), np.float32)
    norm = np.empty((rows, cols), np.float32)
    if n_used < dd * 3:
        return 1, out, norm
    for a in range(dd):
        AtA[a, a] += 1e-9
    ok, coef = gauss_solve(AtA, Aty, 0.0)
    if not ok:
        return 2, out, norm
    tmp = np.zeros((rows, d))
    for r in range(rows):
        for k in range(d):
            acc = 0.0
            for i in range(d):
                acc += prow[r, i] * coef[i * d + k]
            tmp[r, k] = acc
    pc = np.empty((d, cols))          # the column basis, transposed: contiguous rows
    for c in range(cols):
        for k in range(d):
            pc[k, c] = pcol[c, k]
    if d == 4:      # degree 3 (the segmentation's): the sum written out, twice as fast
        for r in range(rows):
            t0, t1, t2, t3 = tmp[r, 0], tmp[r, 1], tmp[r, 2], tmp[r, 3]
            o, nr, ir = out[r], norm[r], img[r]
            for c in range(cols):
                v = t0 * pc[0, c] + t1 * pc[1, c] + t2 * pc[2, c] + t3 * pc[3, c]
                o[c] = min(max(v, lo), hi)
                nr[c] = ir[c] / o[c]
        return 0, out, norm
    row = np.empty(cols)
    for r in range(rows):
        row[:] = 0.0
        for k in range(d):
            t = tmp[r, k]
            pk = pc[k]
            for c in range(cols):
                row[c] += t * pk[c]
        o, nr, ir = out[r], norm[r], img[r]
        for c in range(cols):
            o[c] = min(max(row[c], lo), hi)
        for c in range(cols):
            nr[c] = ir[c] / o[c]
    return 0, out, norm


@_jit
def otsu_threshold(norm, inner, every, hi, t_lo, t_hi):
    """Otsu's threshold of ``norm`` over every ``every``-th row and column of ``inner``,
    as OpenCV computes it on the values scaled by 255 / ``hi`` and truncated to 8 bits
    (the middle of the chosen bin, back on ``norm``'s scale), clipped to
    ``[t_lo, t_hi]``. (The image-wide steps around it stay with OpenCV: a compiled
    3 x 3 closing was 5x slower than its SIMD one.)"""
    rows, cols = norm.shape
    hist = np.zeros(256)
    n = 0
    scale = np.float32(255.0 / hi)
    for r in range(0, rows, every):
        for c in range(0, cols, every):
            if inner[r, c]:
                v = norm[r, c] * scale
                v = min(max(v, np.float32(0.0)), np.float32(255.0))
                hist[int(v)] += 1.0
                n += 1
    t = 0.0
    if n:
        mu = 0.0
        for i in range(256):
            mu += i * hist[i]
        mu /= n
        q1 = mu1 = max_sigma = 0.0
        eps = 1.1920928955078125e-07           # FLT_EPSILON, as OpenCV
        for i in range(256):
            p_i = hist[i] / n
            mu1 *= q1
            q1 += p_i
            q2 = 1.0 - q1
            if min(q1, q2) < eps or max(q1, q2) > 1.0 - eps:
                continue
            mu1 = (mu1 + i * p_i) / q1
            mu2 = (mu - q1 * mu1) / q2
            sigma = q1 * q2 * (mu1 - mu2) * (mu1 - mu2)
            if sigma > max_sigma:
                max_sigma = sigma
                t = float(i)
    return min(max((t + 0.5) * hi / 255.0, t_lo), t_hi)


# ----------------------------------------------------------------------------- the profile
@_jit
def working_grey8(crop, step, lut):
    """The working image of an 8-bit grey crop (:func:`pilevision.profile._working_image`):
    ``cv2.resize(crop, (cols // step, rows // step), INTER_LINEAR)`` then ``lut``, in one
    pass. At an integer factor that resize takes, per working pixel, the 2 x 2 pixels
    around its centre ``(r + 0.5) step - 0.5`` for an even step, averaged with OpenCV's
    rounding (``(sum + 2) >> 2``), and the centre pixel for an odd one: the same values
    (checked on 300 random crops with steps 2-15)."""
    rows, cols = crop.shape[0] // step, crop.shape[1] // step
    out = np.empty((rows, cols), np.float32)
    o = (step - 1) // 2
    if step % 2 == 0:
        for r in range(rows):
            y = r * step + o
            for c in range(cols):
                x = c * step + o
                s = (np.int64(crop[y, x]) + crop[y, x + 1] + crop[y + 1, x]
                     + crop[y + 1, x + 1] + 2) >> 2
                out[r, c] = lut[s]
    else:
        for r in range(rows):
            y = r * step + o
            for c in range(cols):
                out[r, c] = lut[crop[y, c * step + o]]
    return out


@_jit
def band_gather(img, base, u, w, lut):
    """The search band of a grey 8- or 16-bit image through the linearising table ``lut``
    (float32): row ``r`` is column ``u[r]``, image rows ``base[r] - w`` to ``base[r] + w``
    (all inside the image), as ``lut[img[rows, u]]``; what ``np.take`` and ``cv2.LUT`` give
    in :func:`pilevision.profile._profile_from`, in one pass."""
    n = base.size
    m = 2 * w + 1
    out = np.empty((n, m), np.float32)
    for r in range(n):
        c = u[r]
        r0 = base[r] - w
        for t in range(m):
            out[r, t] = lut[img[r0 + t, c]]
    return out


@_jit
def apply_homography(H, x, y):
    """``(x, y)`` (1-D float arrays of one size) through the 3x3 homography ``H``, the same
    operations in the same order as :func:`pilevision.calibrate._apply_h`."""
    a, b, c = H[0, 0], H[0, 1], H[0, 2]
    d, e, f = H[1, 0], H[1, 1], H[1, 2]
    g, h, i = H[2, 0], H[2, 1], H[2, 2]
    n = x.size
    X = np.empty(n)
    Y = np.empty(n)
    for k in range(n):
        wk = g * x[k] + h * y[k] + i
        X[k] = (a * x[k] + b * y[k] + c) / wk
        Y[k] = (d * x[k] + e * y[k] + f) / wk
    return X, Y


@_jit
def _band_edge(band, r, lv, base_r, w):
    """:func:`band_edges` of row ``r`` at level ``lv``: ``(found, j, v)``."""
    m = band.shape[1]
    j = w
    found = False
    for i in range(m - 5, -1, -1):
        if (band[r, i] >= lv and band[r, i + 1] >= lv and band[r, i + 2] >= lv
                and not band[r, i + 3] >= lv and not band[r, i + 4] >= lv):
            found = True
            j = i + 2
            break
    a0, a1 = band[r, j], band[r, j + 1]
    frac = (a0 - lv) / (a0 - a1) if a0 != a1 else 0.5
    return found, j, base_r - w + j + min(max(frac, 0.0), 1.0)


@_jit
def segment_angle_spread(H, inverses, x0, h0, x1, h1):
    """Root sum of squares (rad) of the change of the angle of the segment from ``(x0, h0)``
    to ``(x1, h1)`` (cell-plane cm) when its ends are mapped to the image by ``H`` and
    back by each of ``inverses`` (``(m, 3, 3)``; the angles' differences taken within
    (-pi, pi]); :meth:`pilevision.calibrate.Calibration.slope_angle_error_deg`."""
    us, vs = apply_homography(H, np.array([x0, x1]), np.array([h0, h1]))
    base = math.atan2(h1 - h0, x1 - x0)
    var = 0.0
    for k in range(inverses.shape[0]):
        xs, hs = apply_homography(inverses[k], us, vs)
        d = math.atan2(hs[1] - hs[0], xs[1] - xs[0]) - base
        d -= 2.0 * math.pi * np.rint(d / (2.0 * math.pi))
        var += d * d
    return math.sqrt(var)


@_jit
def band_edges(band, level, base, w):
    """Sub-pixel crossing of ``level`` in each row of ``band`` (one image column per row,
    top to bottom), :func:`pilevision.profile._profile_from`'s edge tracer.

    The edge is the lowest place where >= 3 samples at or above the level are followed by
    >= 2 below it (so a grain hanging above the surface is passed over), at the crossing
    interpolated between its last bright and first dark sample. Returns ``(found, j, v)``:
    whether an edge was found, its last bright sample and the edge's row
    ``base - w + j + fraction`` (``j = w`` where none).
    """
    n = band.shape[0]
    found = np.zeros(n, np.bool_)
    jj = np.full(n, w, np.int64)
    v = np.empty(n)
    for r in range(n):
        found[r], jj[r], v[r] = _band_edge(band, r, level[r], base[r], w)
    return found, jj, v


@_jit
def band_end_means(band, k):
    """Means of the first and of the last ``k`` samples of each row of a float32 ``band``,
    summed in float32 in order (as numpy's ``mean(axis=1)`` does for fewer than 8; the
    profile takes 4)."""
    n, m = band.shape
    top, bottom = np.empty(n, np.float32), np.empty(n, np.float32)
    kk = np.float32(k)
    for r in range(n):
        a = np.float32(0.0)
        b = np.float32(0.0)
        for i in range(k):
            a += band[r, i]
            b += band[r, m - k + i]
        top[r], bottom[r] = a / kk, b / kk
    return top, bottom


@_jit
def box_nanmean(a, h):
    """Mean over the ``2 h + 1`` neighbours of each value (those in range), ignoring NaN;
    NaN where all are NaN. A running sum (what enters the window added, what leaves it
    subtracted), summed afresh every 256 values so that rounding cannot build up: within
    a few 1e-15 of the direct sums for values of order one."""
    n = a.size
    out = np.empty(n)
    s = 0.0
    c = 0
    for i in range(n):
        if i % 256 == 0:
            s = 0.0
            c = 0
            for k in range(max(i - h, 0), min(i + h + 1, n)):
                if math.isfinite(a[k]):
                    s += a[k]
                    c += 1
        else:
            k = i + h
            if k < n and math.isfinite(a[k]):
                s += a[k]
                c += 1
            k = i - h - 1
            if k >= 0 and math.isfinite(a[k]):
                s -= a[k]
                c -= 1
        out[i] = s / c if c > 0 else math.nan
    return out


@_jit
def band_prelude(u, v_c, u0, v0, step, obst_w, any_col, backlight, rows, w, inside):
    """Per full-resolution column ``u`` (coarse surface row ``v_c``) of
    :func:`pilevision.profile._profile_from`: the band's centre row ``base`` (kept ``w``
    inside the image when ``inside``), whether its working column is obstructed or outside
    the interior, and the segmentation's backlight model at the surface (float64)."""
    n = u.size
    nw = obst_w.size
    br = backlight.shape[0]
    base = np.empty(n, np.int64)
    obstructed = np.empty(n, np.bool_)
    b_model = np.empty(n)
    for i in range(n):
        c = min(max((u[i] - u0) // step, 0), nw - 1)
        obstructed[i] = obst_w[c] or not any_col[c]
        b = np.int64(np.rint(v_c[i]))
        if inside:
            b = min(max(b, w), rows - 1 - w)
        base[i] = b
        r = np.int64(np.rint((v_c[i] - v0 + 0.5) / step - 0.5))
        b_model[i] = backlight[min(max(r, 0), br - 1), c]
    return base, obstructed, b_model


@_jit
def _finite_median(a):
    """Median of the finite values of ``a`` (NaN when there are none)."""
    n = 0
    for i in range(a.size):
        if math.isfinite(a[i]):
            n += 1
    v = np.empty(n)
    n = 0
    for i in range(a.size):
        if math.isfinite(a[i]):
            v[n] = a[i]
            n += 1
    return _median(v)


@_jit
def band_surface(band, base, w, b_model, obstructed, v_floor, ncol, min_contrast,
                 floor_margin):
    """The sub-pixel surface in each column's band, :func:`pilevision.profile._profile_from`'s
    edge tracer from the gathered band on (the levels, the thin layer by the floor, the
    checks); returns ``(valid, v_edge, quality)``.

    * Backlight level ``b_s``: ``b_model`` scaled by one factor, the median over the
      unobstructed columns of the band's top 4 samples over it (where finite; 1 if there
      are none).
    * Pile level ``p_s``: the band's bottom 4 samples, obstructed columns left out,
      averaged over ``ncol`` columns (:func:`box_nanmean`; where none is left, the median of
      all).
    * Edge: the 50 % crossing of ``b_s`` and ``p_s`` (:func:`band_edges`).
    * Near the floor (the band's bottom within 2.5 px of ``v_floor``) where an edge lies
      more than ``floor_margin`` px above the floor (a thin layer of pile), the pile level
      is the pile's transmittance (median of bottom / ``b_s`` away from the floor) times
      ``b_s``; the bare floor there keeps its own level, the columns away from the floor
      the level averaged over those away from it; the columns whose level so changed are
      traced again.
    * Valid: found, not obstructed, contrast ``(b_s - p_s) / b_s >= min_contrast``, the
      crossing clear of the band's ends, and within 2 px of the running median of 7 valid
      neighbours (when more than 7 are valid: a grain touching the surface).
    """
    n, m = band.shape
    h = ncol // 2
    top, bottom = band_end_means(band, 4)
    ratio = np.empty(n)
    k = 0
    for i in range(n):
        q = top[i] / max(b_model[i], 1e-6)
        if not obstructed[i] and math.isfinite(q):    # (NaN pixels in a band: left out)
            ratio[k] = q
            k += 1
    kappa = _median(ratio[:k]) if k else 1.0
    b_s = kappa * b_model
    p = np.empty(n)
    for i in range(n):
        p[i] = math.nan if obstructed[i] else bottom[i]
    p_s = box_nanmean(p, h)
    fill = math.nan
    for i in range(n):
        if not math.isfinite(p_s[i]):
            if math.isnan(fill):
                fill = _finite_median(p)
                if math.isnan(fill):
                    fill = 0.0
            p_s[i] = fill
    found, j, v_edge = band_edges(band, 0.5 * (b_s + p_s), base, w)
    near = np.empty(n, np.bool_)
    thin = np.empty(n, np.bool_)
    any_thin = False
    for i in range(n):
        near[i] = base[i] + w > v_floor[i] - 2.5
        thin[i] = near[i] and found[i] and v_floor[i] - v_edge[i] > floor_margin
        any_thin = any_thin or thin[i]
    if any_thin:
        p_pile = np.empty(n)
        p_bare = np.empty(n)
        tau = np.empty(n)
        for i in range(n):
            p_pile[i] = math.nan if near[i] else p[i]
            p_bare[i] = p[i] if near[i] and not thin[i] else math.nan
            tau[i] = p_pile[i] / max(b_s[i], 1e-6)
        tau_s = _finite_median(tau)
        if math.isnan(tau_s):
            tau_s = 0.0
        ps_pile = box_nanmean(p_pile, h)
        for i in range(n):
            if not math.isfinite(ps_pile[i]):
                ps_pile[i] = tau_s * b_s[i]
        ps_bare = box_nanmean(p_bare, h)
        n_redo = 0
        redo = np.empty(n, np.int64)
        for i in range(n):
            if not math.isfinite(ps_bare[i]):
                ps_bare[i] = ps_pile[i]
            if near[i]:
                new = tau_s * b_s[i] if thin[i] else ps_bare[i]
            else:
                new = ps_pile[i]
            if abs(new - p_s[i]) > 1e-9 * max(abs(p_s[i]), 1e-9):
                redo[n_redo] = i
                n_redo += 1
            p_s[i] = new
        for q in range(n_redo):     # the columns whose pile level changed, traced again
            i = redo[q]
            found[i], j[i], v_edge[i] = _band_edge(band, i, 0.5 * (b_s[i] + p_s[i]), base[i], w)
    quality = np.empty(n)
    valid = np.empty(n, np.bool_)
    n_valid = 0
    for i in range(n):
        quality[i] = (b_s[i] - p_s[i]) / b_s[i] if b_s[i] > 0 else 0.0
        valid[i] = (found[i] and not obstructed[i] and quality[i] >= min_contrast
                    and j[i] >= 3 and j[i] < m - 5)
        n_valid += valid[i]
    if n_valid > 7:
        vi = np.empty(n_valid, np.int64)
        k = 0
        for i in range(n):
            if valid[i]:
                vi[k] = i
                k += 1
        med = running_median7(v_edge[vi])
        for q in range(n_valid):
            if abs(v_edge[vi[q]] - med[q]) > 2.0:
                valid[vi[q]] = False
    return valid, v_edge, quality


@_jit
def _stable_order(x):
    """Indices that sort ``x`` (finite) stably: an insertion sort, linear for the nearly
    sorted x of a profile (x follows the image column but for the camera's tilt)."""
    n = x.size
    o = np.arange(n)
    for i in range(1, n):
        k = o[i]
        v = x[k]
        q = i
        while q > 0 and x[o[q - 1]] > v:
            o[q] = o[q - 1]
            q -= 1
        o[q] = k
    return o


@_jit
def surface_finish(x, h, valid, quality, v_edge, u, edge_px, cell_w, floor_h,
                   cloud_contrast):
    """The last checks and the order of :func:`pilevision.profile._profile_from`'s points.

    Points within ``edge_px`` of a wall are not valid. Where more than 20 are valid, those
    in the upper half of the pile (above half the highest; more than 10 of them) whose
    contrast is below ``cloud_contrast`` times their median are not either (a cloud of
    grains resting on the surface). Valid points below ``floor_h`` are ``on_floor``. Heights
    of the others become NaN and their contrast 0; everything is put in order of x (stably).
    The noise is ``1.4826 MAD / sqrt 6`` of the valid heights' second differences (NaN with
    10 or fewer). Returns ``(x, h, quality, valid, on_floor, u, v, order, n_cloud, noise)``.
    """
    n = x.size
    n_valid = 0
    h_top = -math.inf
    for i in range(n):
        if valid[i] and not (x[i] > edge_px and x[i] < cell_w - edge_px):
            valid[i] = False
        if valid[i]:
            n_valid += 1
            h_top = max(h_top, h[i])
    n_cloud = 0
    if n_valid > 20:
        n_thick = 0
        for i in range(n):
            if valid[i] and h[i] > 0.5 * h_top:
                n_thick += 1
        if n_thick > 10:
            q = np.empty(n_thick)
            k = 0
            for i in range(n):
                if valid[i] and h[i] > 0.5 * h_top:
                    q[k] = quality[i]
                    k += 1
            q_ref = _median(q)
            for i in range(n):
                if valid[i] and h[i] > 0.5 * h_top and quality[i] < cloud_contrast * q_ref:
                    valid[i] = False
                    n_cloud += 1
    order = _stable_order(x)
    xo, ho, qo = np.empty(n), np.empty(n), np.empty(n)
    vo, uo = np.empty(n), np.empty(n)
    valo, flo = np.empty(n, np.bool_), np.empty(n, np.bool_)
    n_valid = 0
    for k in range(n):
        i = order[k]
        ok = valid[i]
        xo[k] = x[i]
        ho[k] = h[i] if ok else math.nan
        qo[k] = quality[i] if ok else 0.0
        valo[k] = ok
        flo[k] = ok and h[i] < floor_h
        uo[k] = u[i]
        vo[k] = v_edge[i] if ok else math.nan
        n_valid += ok
    noise = math.nan
    if n_valid > 10:
        hv = np.empty(n_valid)
        k = 0
        for i in range(n):
            if valo[i]:
                hv[k] = ho[i]
                k += 1
        noise = 1.4826 * mad(hv[2:] - 2 * hv[1:-1] + hv[:-2]) / math.sqrt(6)
    return xo, ho, qo, valo, flo, uo, vo, order, n_cloud, noise


# ----------------------------------------------------------------------------- covariance
@_jit
def residual_acf(psi, starts, stops, maxlag):
    """Autocorrelation of ``psi`` at lags 1..maxlag from pairs within one run
    ``[starts[k], stops[k])`` (one flank), normalised by the lag-0 sum."""
    acc = np.zeros(maxlag)
    c0 = 0.0
    for i in range(psi.size):
        c0 += psi[i] * psi[i]
    if not c0 > 0:
        return acc
    for k in range(starts.size):
        a, b = starts[k], stops[k]
        for lag in range(1, min(maxlag, b - a - 1) + 1):
            s = 0.0
            for i in range(a, b - lag):
                s += psi[i + lag] * psi[i]
            acc[lag - 1] += s
    return acc / c0



@_jit
def noise_correlation(rho_hat, n, k):
    """:func:`pilevision._lsq._noise_correlation` (see there): ``(rho[1..L], delta)``."""
    delta = k / n
    if rho_hat.size == 0:
        return rho_hat.copy(), delta
    csum = np.cumsum(rho_hat)
    rho_L = 0
    for _ in range(50):
        thr = -delta / (1.0 - delta)
        rho_L = rho_hat.size
        for i in range(rho_hat.size):
            if rho_hat[i] <= thr:
                rho_L = i
                break
        tau = 1.0 + 2.0 * ((1.0 - delta) * (csum[rho_L - 1] if rho_L else 0.0)
                           + delta * rho_L)
        d_new = min(max(tau, 1.0) * k / n, 0.5)
        if abs(d_new - delta) <= 1e-9:
            delta = d_new
            break
        delta = d_new
    return rho_hat[:rho_L] * (1.0 - delta) + delta, delta

@_jit
def lagged_meat(J, starts, stops, rho):
    """``sum_{l=1..L} rho_l sum_i (J_i J_{i+l}^T + J_{i+l} J_i^T)`` over pairs within one
    run (flank): ``J^T R J`` with ``R_ik = rho_|i-k|`` for ``1 <= |i - k| <= L``.

    ``R J`` is built column by column as two shifted sums per lag over a contiguous copy
    of the run's columns (branch-free inner loops), then ``J^T (R J)``: 2.4x faster than
    row by row, the same sums in another order (1e-15 relative)."""
    P = J.shape[1]
    L = rho.size
    B = np.zeros((P, P))
    if L == 0:
        return B
    for k in range(starts.size):
        a, b = starts[k], stops[k]
        m = b - a
        Jt = np.empty((P, m))
        for i in range(m):
            for c in range(P):
                Jt[c, i] = J[a + i, c]
        RJ = np.zeros((P, m))
        for c in range(P):
            jc = Jt[c]
            oc = RJ[c]
            for lag in range(1, min(L, m - 1) + 1):
                r = rho[lag - 1]
                for i in range(m - lag):
                    oc[i] += r * jc[i + lag]
                for i in range(lag, m):
                    oc[i] += r * jc[i - lag]
        for c in range(P):
            for d in range(P):
                acc = 0.0
                for i in range(m):
                    acc += Jt[c, i] * RJ[d, i]
                B[c, d] += acc
    return 0.5 * (B + B.T)


# ----------------------------------------------------------------------------- segmentation
@njit(cache=True, error_model="numpy", fastmath=True)   # (sums in any order: a statistic)
def line_sums(norm, lit, axis):
    """Sums of ``norm`` over the ``lit`` pixels of each row (``axis=1``) or column
    (``axis=0``), and their counts, branch-free. (It calls nothing: fastmath would carry
    into a callee compiled from here, and the NaN and zero-pivot checks of
    :func:`gauss_solve` must stay.)"""
    rows, cols = norm.shape
    n_lines = rows if axis == 1 else cols
    s = np.zeros(n_lines, np.float32)
    n = np.zeros(n_lines, np.int64)
    for r in range(rows):
        if axis == 1:
            acc = np.float32(0.0)
            cnt = 0
            for c in range(cols):
                acc += norm[r, c] * lit[r, c]
                cnt += lit[r, c]
            s[r] = acc
            n[r] = cnt
        else:
            for c in range(cols):
                s[c] += norm[r, c] * lit[r, c]
                n[c] += lit[r, c]
    return s, n


@_jit
def line_profile_rms(s, n, min_px):
    """The relative rms, about a least-squares quadratic in the line index (scaled to
    [-1, 1]), of the means ``s / n`` of the lines with ``n >= min_px``
    (:func:`line_sums`); 0 with fewer than 8 such lines."""
    n_lines = s.size
    idx = np.empty(n_lines, np.int64)
    m = 0
    for k in range(n_lines):
        if n[k] >= min_px:
            idx[m] = k
            m += 1
    if m < 8:
        return 0.0
    lo, hi = idx[0], idx[m - 1]
    mid, half = 0.5 * (lo + hi), max(0.5 * (hi - lo), 0.5)
    # normal equations of y = b0 + b1 t + b2 t^2
    A = np.zeros((3, 3))
    b = np.zeros(3)
    y = np.empty(m)
    t = np.empty(m)
    for q in range(m):
        k = idx[q]
        y[q] = s[k] / n[k]
        t[q] = (k - mid) / half
        p1, p2 = t[q], t[q] * t[q]
        A[0, 0] += 1.0
        A[0, 1] += p1
        A[0, 2] += p2
        A[1, 2] += p1 * p2
        A[2, 2] += p2 * p2
        b[0] += y[q]
        b[1] += p1 * y[q]
        b[2] += p2 * y[q]
    A[1, 1] = A[0, 2]
    A[1, 0], A[2, 0], A[2, 1] = A[0, 1], A[0, 2], A[1, 2]
    ok, beta = gauss_solve(A, b, 0.0)
    if not ok:
        return 0.0
    ss = 0.0
    for q in range(m):
        e = y[q] - (beta[0] + beta[1] * t[q] + beta[2] * t[q] * t[q])
        ss += e * e
    return math.sqrt(ss / m) / max(_median(y), 1e-6)


@_jit
def column_scan(inner, dark, norm, top_r, reach):
    """Per column of the working grid: the lowest lit interior row (``inner & ~dark``; -1
    if none), and over the ``reach`` rows just above it (inside the cell, below its top
    row + 1, not touching the surface row above): the count of interior pixels, the sum of
    their normalised brightness (capped at 1.2) and the count of dark ones."""
    rows, cols = inner.shape
    lowest = np.full(cols, -1, np.int64)
    n_above = np.zeros(cols, np.int64)
    sum_above = np.zeros(cols)
    dark_above = np.zeros(cols, np.int64)
    for c in range(cols):
        low = -1
        for r in range(rows - 1, -1, -1):
            if inner[r, c] and not dark[r, c]:
                low = r
                break
        lowest[c] = low
        for r in range(max(low - 1 - reach, top_r[c] + 2, 0), low - 1):
            if inner[r, c]:
                n_above[c] += 1
                sum_above[c] += min(norm[r, c], 1.2)
                if dark[r, c]:
                    dark_above[c] += 1
    return lowest, n_above, sum_above, dark_above



@_jit
def _interp_int(n, xp, fp):
    """``np.interp(arange(n), xp, fp)`` for increasing integer ``xp`` (numpy's formula:
    the left point's value plus the slope times the distance; the ends held)."""
    out = np.empty(n)
    m = xp.size
    j = 0
    for i in range(n):
        if i <= xp[0]:
            out[i] = fp[0]
            continue
        if i >= xp[m - 1]:
            out[i] = fp[m - 1]
            continue
        while xp[j + 1] <= i:
            j += 1
        if i == xp[j]:
            out[i] = fp[j]
        else:
            slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
            out[i] = slope * (i - xp[j]) + fp[j]
    return out


@_jit
def _strided_median(img, mask, every, also, use_also):
    """Median of the finite values of ``img[::every, ::every]`` where ``mask`` (and
    ``also``, with ``use_also``) is True there; NaN where none is."""
    rows, cols = img.shape
    n = 0
    for r in range(0, rows, every):
        for c in range(0, cols, every):
            if mask[r, c] and (not use_also or also[r, c]) and math.isfinite(img[r, c]):
                n += 1
    v = np.empty(n)
    n = 0
    for r in range(0, rows, every):
        for c in range(0, cols, every):
            if mask[r, c] and (not use_also or also[r, c]) and math.isfinite(img[r, c]):
                v[n] = img[r, c]
                n += 1
    return _median(v)


@_jit
def segment_columns(small, norm, dark, interior, inner, any_in, top_r, floor_r, on_floor,
                    reach, v0, step, margin, thr):
    """:func:`pilevision.segment._segment_working` from the pile mask on (see the module
    notes there): per working column the coarse surface (:func:`column_scan`, refined to
    the 50 % crossing of the normalised image between the lowest lit pixel and the one
    below, the level halfway between 1 and the pile's median, at most 0.3, over every 3rd
    pixel), the obstructed columns (dilated by ``margin``), the surface row in
    full-resolution v where measured, the resting pile below the surface (interpolated
    across the columns without one), and the pile's and the lit cell's median levels
    (every 5th pixel). Returns ``(surface_v, obstructed, rest, pile_fraction, empty,
    pile_level, backlight_level)``; ``empty``: under 0.2 % of the interior or fewer than 3
    columns 2 working px tall (then ``rest`` is all False, ``pile_fraction`` 0)."""
    rows, cols = norm.shape
    lowest, n_above, sum_above, dark_above = column_scan(inner, dark, norm, top_r, reach)
    p_med = _strided_median(norm, dark, 3, dark, False)
    p_norm = 0.1 if math.isnan(p_med) else min(0.3, p_med)
    level32 = np.float32(0.5 * (1.0 + p_norm))
    surf_r = np.empty(cols)
    obstructed = np.zeros(cols, np.bool_)
    any_obst = False
    for c in range(cols):
        low = lowest[c]
        surf_r[c] = low + 0.5
        if low >= 0 and low + 1 < rows:
            a = norm[low, c]
            b = norm[min(low + 1, rows - 1), c]
            fr = (a - level32) / (a - b) if a > b else np.float32(0.5)   # (in float32)
            surf_r[c] = low + min(max(fr, 0.0), 1.0)
        if any_in[c]:
            nd = max(n_above[c], 1)
            obstructed[c] = (low < 0 or dark_above[c] > 0.5 * nd
                             or sum_above[c] < 0.6 * n_above[c] or low <= top_r[c])
            any_obst = any_obst or obstructed[c]
    if any_obst:
        grown = np.zeros(cols, np.bool_)
        for c in range(cols):
            if obstructed[c]:
                for q in range(max(c - margin, 0), min(c + margin + 1, cols)):
                    grown[q] = True
        for c in range(cols):
            obstructed[c] = grown[c] and any_in[c]
    surface_v = np.full(cols, math.nan)
    n_good = 0
    for c in range(cols):
        if any_in[c] and not obstructed[c] and lowest[c] >= 0 and on_floor[c]:
            surface_v[c] = v0 + (surf_r[c] + 0.5) * step - 0.5
            n_good += 1
    gi = np.empty(n_good, np.int64)
    k = 0
    for c in range(cols):
        if math.isfinite(surface_v[c]):
            gi[k] = c
            k += 1
    if n_good >= 2:
        sr_all = _interp_int(cols, gi, surf_r[gi])
    else:
        sr_all = np.full(cols, float(rows))
    rest = np.empty((rows, cols), np.bool_)
    n_rest = 0
    n_interior = 0
    any_good = n_good > 0
    for r in range(rows):
        rf = r + 0.5
        for c in range(cols):               # (no branch on the pixel: twice as fast)
            inside = interior[r, c]
            v = inside & any_good & (rf > sr_all[c])
            rest[r, c] = v
            n_interior += inside
            n_rest += v
    pile_fraction = n_rest / max(n_interior, 1)
    n_tall = 0
    for c in range(cols):
        if math.isfinite(surface_v[c]) and any_in[c] and (floor_r[c] + 0.5) - sr_all[c] >= 2.0:
            n_tall += 1
    empty = pile_fraction < 0.002 or n_tall < 3
    if empty:
        rest[:, :] = False
        pile_fraction = 0.0
    pile_level = _strided_median(small, rest, 5, rest, False)
    lit = np.empty((rows, cols), np.bool_)
    for r in range(0, rows, 5):
        for c in range(0, cols, 5):
            lit[r, c] = norm[r, c] > thr
    backlight_level = _strided_median(small, inner, 5, lit, True)
    return surface_v, obstructed, rest, pile_fraction, empty, pile_level, backlight_level


# ----------------------------------------------------------------------------- the peak
@_jit
def _line(x, y, keep):
    """Least-squares slope and intercept of the points where ``keep``; NaN if degenerate."""
    n = 0
    sx = sy = 0.0
    for i in range(x.size):
        if keep[i]:
            n += 1
            sx += x[i]
            sy += y[i]
    xm, ym = sx / n, sy / n
    sxx = sxy = 0.0
    for i in range(x.size):
        if keep[i]:
            dx = x[i] - xm
            sxx += dx * dx
            sxy += dx * y[i]
    if not sxx > 0:
        return math.nan, math.nan
    m = sxy / sxx
    return m, ym - m * xm


@_jit
def _select(a, k):
    """The k-th smallest value of ``a`` (reordered in place): Hoare's quickselect with a
    median-of-three pivot. (numba's np.median and np.sort take seconds to compile.)"""
    lo, hi = 0, a.size - 1
    while hi > lo:
        mid = (lo + hi) // 2
        if a[mid] < a[lo]:
            a[mid], a[lo] = a[lo], a[mid]
        if a[hi] < a[lo]:
            a[hi], a[lo] = a[lo], a[hi]
        if a[hi] < a[mid]:
            a[hi], a[mid] = a[mid], a[hi]
        pivot = a[mid]
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@_jit
def _median(v):
    """Median of ``v`` (a copy is reordered; NaN if empty). ``v`` must hold no NaN (the
    result would be arbitrary): the callers pass finite values."""
    n = v.size
    if n == 0:
        return math.nan
    a = v.copy()
    upper = _select(a, n // 2)
    if n % 2:
        return upper
    return 0.5 * (upper + _select(a[:n // 2], n // 2 - 1))


@_jit
def mad(v):
    """Median absolute deviation from the median of the finite values ``v`` (unscaled)."""
    m = _median(v)
    return _median(np.abs(v - m))


@_jit
def trimmed_line(x, y):
    """Line through ``(x, y)`` refitted once without the points beyond 3 robust sigmas
    (``1.4826 median |residual|``, at least 1e-4); NaN with fewer than 4 points kept."""
    n = x.size
    if n < 4:
        return math.nan, math.nan
    keep = np.ones(n, np.bool_)
    m, c = _line(x, y, keep)
    r = np.abs(y - (m * x + c))
    s = max(1.4826 * _median(r), 1e-4)
    nk = 0
    for i in range(n):
        keep[i] = r[i] < 3 * s
        nk += keep[i]
    if nk == n:
        return m, c
    if nk < 4:
        return math.nan, math.nan
    return _line(x, y, keep)


@_jit
def peak_in_window(xv, hv, gap, window):
    """:func:`pilevision.profile._peak_in_window`: from the highest point, twice, the lines
    of the points within ``window`` on each side beyond ``gap`` (:func:`trimmed_line`,
    at least 6 a side) intersected, the apex moved there. Returns ``(x_p, h_m, one)``;
    ``one``: only one flank near the peak (then ``x_p`` as it got and ``h_m`` the highest
    point)."""
    n = xv.size
    if n == 0:
        return math.nan, math.nan, True
    i0 = 0
    for i in range(1, n):
        if hv[i] > hv[i0]:
            i0 = i
    x0, top = xv[i0], hv[i0]
    xl, hl = np.empty(n), np.empty(n)
    xr, hr = np.empty(n), np.empty(n)
    mL = cL = math.nan
    for _ in range(2):
        nl = nr = 0
        for i in range(n):
            if abs(xv[i] - x0) <= window:
                if xv[i] < x0 - gap:
                    xl[nl], hl[nl] = xv[i], hv[i]
                    nl += 1
                elif xv[i] > x0 + gap:
                    xr[nr], hr[nr] = xv[i], hv[i]
                    nr += 1
        if nl < 6 or nr < 6:
            return x0, top, True
        mL, cL = trimmed_line(xl[:nl], hl[:nl])
        mR, cR = trimmed_line(xr[:nr], hr[:nr])
        if not (mL > 0.05 and mR < -0.05):
            return x0, top, True
        xp = (cR - cL) / (mL - mR)
        if abs(xp - x0) > window / 2:
            return x0, top, True
        x0 = xp
    return x0, mL * x0 + cL, False


@_jit
def running_median7(a):
    """Median of each value's 7 neighbours, the ends extended by repeating the end values
    (``scipy.ndimage.median_filter(a, 7, mode="nearest")``)."""
    n = a.size
    out = np.empty(n)
    win = np.empty(7)
    for i in range(n):
        for k in range(7):          # insertion sort of the window (np.sort is slow at 7)
            v = a[min(max(i + k - 3, 0), n - 1)]
            q = k
            while q > 0 and win[q - 1] > v:
                win[q] = win[q - 1]
                q -= 1
            win[q] = v
        out[i] = win[3]
    return out

@_jit
def on_grid6(a):
    """Whether every value of ``a`` (2-D float) but NaN is below 1e9 in magnitude and a
    multiple of 1e-6 as ``np.round(v, 6)`` makes it (``rint(v * 1e6) / 1e6 == v``, numpy's
    formula)."""
    m, n = a.shape
    for i in range(m):
        for j in range(n):
            v = a[i, j]
            if v != v:
                continue
            if not abs(v) < 1e9 or np.rint(v * 1e6) / 1e6 != v:
                return False
    return True


@_jit
def fixed6_rows(a, prefix):
    """CSV lines of the rows of ``a`` (2-D float, every finite value a multiple of 1e-6
    below 1e9 in magnitude): ``prefix`` (bytes as uint8) then the cells with six decimals,
    NaN empty, comma-separated, one line each; returns the bytes (uint8)."""
    m, n = a.shape
    npre = prefix.size
    out = np.empty(m * (npre + n * 19 + 1), np.uint8)
    pos = 0
    digits = np.empty(20, np.uint8)
    for i in range(m):
        for q in range(npre):
            out[pos] = prefix[q]
            pos += 1
        for j in range(n):
            if j:
                out[pos] = 44                      # ','
                pos += 1
            v = a[i, j]
            if v != v:
                continue
            k = np.int64(np.rint(v * 1e6))
            if k < 0:
                out[pos] = 45                      # '-'
                pos += 1
                k = -k
            frac = k % 1000000
            whole = k // 1000000
            nd = 0
            while True:
                digits[nd] = 48 + whole % 10
                nd += 1
                whole //= 10
                if whole == 0:
                    break
            for q in range(nd - 1, -1, -1):
                out[pos] = digits[q]
                pos += 1
            out[pos] = 46                          # '.'
            pos += 1
            for q in range(5, -1, -1):
                out[pos + q] = 48 + frac % 10
                frac //= 10
            pos += 6
        out[pos] = 10                              # newline
        pos += 1
    return out[:pos]


def warm() -> None:
    """Load every kernel for the argument types the per-frame stages pass (from the cache;
    compiled first on a new install), so that processes forked after this start at full
    speed instead of each loading them at its first frame (about 1.4 s)."""
    x = np.linspace(1.0, 2.0, 8)
    i8 = np.zeros(8, np.int64)
    J = np.ones((8, 3))
    one = np.ones(1, np.int64)
    loss_arrays(1, x)
    wedge_line(x, x, 1.0, 0.1, 1, 3)
    omega_refine(x, x)
    omega_array(x)
    omega_derivatives(x, x, x, 0.1, 0.1, 1.0)
    assemble(i8, x, x, x, x, x, x, 1)
    weigh(x, J, x, x, False, True, 1, 0.1)
    gauss_solve(np.eye(2), np.ones(2), 0.0)
    edge_shift(J, np.ones(3, np.bool_), x, x, x, x, x, 0.5, 2.0, np.ones(8, np.bool_), False)
    band_edges(np.ones((2, 9), np.float32), x[:2], i8[:2], 2)
    lut8, lut16 = np.zeros(256, np.float32), np.zeros(65536, np.float32)
    band_gather(np.zeros((8, 3), np.uint8), i8[:2] + 3, i8[:2], 2, lut8)
    working_grey8(np.zeros((9, 9), np.uint8)[1:7, 1:7], 2, lut8)   # a crop: a strided view
    band_gather(np.zeros((8, 3), np.uint16), i8[:2] + 3, i8[:2], 2, lut16)
    H = np.eye(3)
    H.setflags(write=False)         # a Calibration's matrices are read-only
    apply_homography(H, x, x)
    apply_homography(np.eye(3), x, x)
    inv8 = np.zeros((8, 3, 3)) + np.eye(3)
    inv8.setflags(write=False)
    segment_angle_spread(H, inv8, 0.0, 1.0, 1.0, 0.0)
    band_end_means(np.ones((2, 9), np.float32), 4)
    base2, obs2, bm2 = band_prelude(i8[:2], x[:2], 0, 0.0, 1, np.zeros(2, np.bool_),
                                    np.ones(2, np.bool_), np.ones((4, 2), np.float32), 8, 2,
                                    True)
    band_surface(np.ones((2, 9), np.float32), base2, 2, bm2, obs2, x[:2] + 10.0, 9, 0.3, 1.5)
    surface_finish(x, x, np.ones(8, np.bool_), x, x, i8, 0.1, 5.0, 0.1, 0.8)
    box_nanmean(x, 1)
    residual_acf(x, 0 * one, 8 * one, 2)
    lagged_meat(J, 0 * one, 8 * one, x[:2])
    inner, top = np.ones((4, 2), np.bool_), np.zeros(2, np.int64)
    inner.setflags(write=False)     # the segmentation's cached geometry is read-only
    top.setflags(write=False)
    column_scan(inner, np.zeros((4, 2), np.bool_), np.ones((4, 2), np.float32), top, 1)
    one2 = np.ones(2, np.bool_)
    one2.setflags(write=False)
    segment_columns(np.ones((4, 2), np.float32), np.ones((4, 2), np.float32),
                    np.zeros((4, 2), np.bool_), inner, inner, one2, top, top, one2, 1, 0.0, 1,
                    1, 0.5)
    sums = line_sums(np.ones((4, 2), np.float32), np.ones((4, 2), np.bool_), 1)
    line_profile_rms(*sums, 20)
    trimmed_line(x, x)
    peak_in_window(x, x, 0.01, 1.5)
    mad(x)
    shape_irls(np.ones((8, 2)) + J[:, :2] * x[:, None], x, x, math.nan, True)
    shape_guess(x, 3.0 - x, 3.0, 1.0, 1.0, False, True, 0.0)
    shape_guess(x, 3.0 - x, 3.0, -1.0, 1.0, True, False, 0.0)
    running_median7(x)
    free = np.ones(3, np.bool_)
    g, A = normal_equations(J, x, x, x, free)
    lm_trial(A + np.eye(3), g, 1e-3, x[:3], free, x[:3] - 1.0, x[:3] + 1.0)
    noise_correlation(x, 100, 3)
    sandwich_cov(J, x, x, x, free, x, i8, 1)
    bx = np.ones((2, 4))
    bx.setflags(write=False)        # the bases are cached read-only
    bf = np.ones((10, 4), np.float32)
    bf.setflags(write=False)
    inner10 = np.ones((10, 10), np.bool_)
    inner10.setflags(write=False)   # the segmentation's cached interior
    backlight_model(np.ones((10, 10), np.float32), inner10, 0.5, 0.0, 2.0, 5, bx, bx, bf, bf)
    otsu_threshold(np.ones((10, 10), np.float32), inner10, 3, 1.5, 0.2, 0.8)
    p0 = np.array([0.0, 1.0, 0.5])
    lm_solve(x, 2.0 - x, i8, x * 0 + 1.0, 1, 2.0, True, np.zeros(0, np.bool_), False,
             np.zeros(0, np.int64), False, False, 0.01, True, 1, 0.05, p0, free,
             p0 - 1.0, p0 + 1.0, 2, 1e-10, 1e-13, np.zeros(0), False, 1e-3, 5.0, 4.0)
    fixed6_rows(np.zeros((2, 3)), np.frombuffer(b"x,0,", np.uint8))   # read-only, as given
    on_grid6(np.zeros((2, 3)))
