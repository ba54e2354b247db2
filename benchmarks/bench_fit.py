"""Speed of the flank fit: pilevision's LM (explicit Wright-omega form, analytic Jacobian)
against the naive approach (brentq inversion of x(h) for every point inside curve_fit).

Both solve the same least-squares problem (vertical residuals, linear loss, no tail cut
active) on one noisy 2000-point BCRE flank; the script checks that they agree to 1e-6
(relative) and prints the time of each, measured in this run, and their ratio. It also
times the default call (orthogonal residuals, soft-L1, tail cut, wedge comparison).

Run: ``python benchmarks/bench_fit.py``. Timings are CPU time of this process
(``time.process_time``, best of several repeats, one thread), so that other jobs on a
shared machine inflate them less than wall time would.
"""

from __future__ import annotations

import math
import time
import timeit

import numpy as np
from scipy.optimize import brentq, curve_fit

from pilevision.fit.flank import fit_flank
from pilevision.fit.models import h_of_x, s_of_h, slope_of_x

H_M, T_R, A, X_P, SIGMA, N = 15.0, 1.0, 0.5, 4.0, 0.01, 2000


def make_flank(seed=0, h_end=0.2):
    """A BCRE flank from the peak down to h = h_end (cm), normal noise SIGMA."""
    s_end = float(s_of_h(h_end, h_m=H_M, t_r=T_R, a=A))
    x = np.linspace(X_P + 0.01, X_P + s_end, N)
    h = h_of_x(x, x_p=X_P, h_m=H_M, t_r=T_R, a=A)
    m = slope_of_x(x, x_p=X_P, h_m=H_M, t_r=T_R, a=A)
    rng = np.random.default_rng(seed)
    return x, h + SIGMA * np.sqrt(1 + m * m) * rng.normal(size=N)


def naive_model(x, x_p, t_r, a):
    """h(x) by inverting x(h) = x_p + (h_m - h)/t_r + (a/t_r) ln(h_m/h) point by point."""
    out = np.empty(x.size)
    for i, xi in enumerate(x):
        def f(h, xi=xi):
            return x_p + (H_M - h) / t_r + (a / t_r) * math.log(H_M / h) - xi
        out[i] = brentq(f, 1e-12, 2.0 * H_M + 10.0, xtol=1e-14, rtol=1e-15)
    return out


def main() -> int:
    x, h = make_flank()
    kw = dict(h_m_cm=H_M, model="alonso-herrmann", noise_cm=SIGMA, loss="linear",
              residual="vertical", compare_tail=False)
    fast = fit_flank(x, h, **kw)
    p_fast = np.array([fast.x_p_cm, fast.t_r, fast.a_cm])
    p0 = p_fast * np.array([1.0, 1.02, 1.1]) + np.array([0.01, 0.0, 0.0])  # a nearby start
    t0 = time.process_time()
    p_naive, _ = curve_fit(naive_model, x, h, p0=p0, xtol=1e-12, ftol=1e-12)
    t_naive = time.process_time() - t0
    rel = np.max(np.abs(p_naive - p_fast) / np.abs(p_naive))
    def best(fn):
        return min(timeit.repeat(fn, number=20, repeat=7, timer=time.process_time)) / 20

    t_fast = best(lambda: fit_flank(x, h, **kw))
    dkw = dict(h_m_cm=H_M, gamma_per_s=23.0, noise_cm=SIGMA)
    t_def = best(lambda: fit_flank(x, h, **dkw))
    t_main = best(lambda: fit_flank(x, h, compare_tail=False, **dkw))
    xe, he = make_flank(h_end=0.0005)  # with the far tail below the noise
    t_tail = best(lambda: fit_flank(xe, he, compare_tail=False, **dkw))
    print(f"points                        : {N}")
    print(f"naive (brentq in curve_fit)   : {t_naive * 1e3:10.1f} ms  params {p_naive}")
    print(f"pilevision LM (same problem)  : {t_fast * 1e3:10.3f} ms  params {p_fast}")
    print(f"max relative difference       : {rel:.2e}  ({'OK' if rel < 1e-6 else 'FAIL'} < 1e-6)")
    print(f"speed-up ratio                : {t_naive / t_fast:10.0f} x")
    print(f"default fit (soft_l1, orth.)  : {t_main * 1e3:10.3f} ms  without wedge comparison")
    print(f"default fit + tail test       : {t_def * 1e3:10.3f} ms")
    print(f"default, flank with far tail  : {t_tail * 1e3:10.3f} ms  (cut below 2 sigma)")
    return 0 if rel < 1e-6 else 1


if __name__ == "__main__":
    raise SystemExit(main())
