"""Power-law fits t = c x^p in log-log space, and where two fitted or measured series cross."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PowerFit:
    """t = prefactor · x^exponent fitted to ``points`` (x, t) pairs in log-log space.

    ``exponent_se`` is the slope's standard error (None with 2 points), ``r2`` the coefficient
    of determination of log t, ``cov`` the (2, 2) covariance of (log prefactor, exponent).
    """

    exponent: float
    exponent_se: float | None
    prefactor: float
    r2: float
    points: int
    x_min: float
    x_max: float
    cov: tuple[tuple[float, float], tuple[float, float]] | None = None

    def __call__(self, x):
        return self.prefactor * np.asarray(x, dtype=float) ** self.exponent

    def solve_for(self, t: float) -> float:
        """The x at which the fitted time is t; inf when the fit never reaches t (exponent
        <= 0 with t above the prefactor, or an x beyond float range: a near-flat fit of
        seconds-long timings)."""
        ratio = t / self.prefactor
        if self.exponent <= 0:
            return math.inf if ratio > 1 else 0.0
        log_x = math.log(ratio) / self.exponent
        return math.exp(log_x) if log_x < 700 else math.inf

    def describe(self) -> str:
        se = "" if self.exponent_se is None else f" ± {self.exponent_se:.2f}"
        return (f"{self.exponent:.2f}{se} (R² = {self.r2:.3f}, {self.points} points, "
                f"x = {self.x_min:g} to {self.x_max:g})")


def power_law_fit(x, t) -> PowerFit:
    """Least squares fit of log t = log c + p log x.  x, t: (k,) positive, k >= 2 distinct x."""
    x, t = np.asarray(x, dtype=float), np.asarray(t, dtype=float)
    if x.shape != t.shape or x.ndim != 1:
        raise ValueError(f"x and t must be 1-D of one length, got {x.shape} and {t.shape}")
    if not (np.all(x > 0) and np.all(t > 0) and np.all(np.isfinite(x * t))):
        raise ValueError("power_law_fit needs finite positive x and t")
    if np.unique(x).size < 2:
        raise ValueError(f"power_law_fit needs at least 2 distinct x, got {x.tolist()}")
    lx, lt = np.log(x), np.log(t)
    X = np.stack([np.ones_like(lx), lx], axis=1)
    coef, *_ = np.linalg.lstsq(X, lt, rcond=None)
    resid = lt - X @ coef
    ss_res, ss_tot = float(resid @ resid), float(((lt - lt.mean()) ** 2).sum())
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0
    k = x.size
    cov = se = None
    if k > 2:
        c = ss_res / (k - 2) * np.linalg.inv(X.T @ X)
        cov = ((float(c[0, 0]), float(c[0, 1])), (float(c[1, 0]), float(c[1, 1])))
        se = math.sqrt(c[1, 1])
    return PowerFit(float(coef[1]), se, float(math.exp(coef[0])), r2, k, float(x.min()),
                    float(x.max()), cov)


def crossing(a: PowerFit, b: PowerFit, draws: int = 4000, seed: int = 0) -> dict | None:
    """Where the fits meet (a(x) = b(x)), with a 68 % interval from their covariances.

    Returns None for parallel fits; ``interval`` is None unless both fits have 3+ points.
    ``inside`` says whether x lies within both fits' x ranges (otherwise it is extrapolated).
    """
    dp = a.exponent - b.exponent
    if abs(dp) < 1e-12:
        return None
    x = math.exp((math.log(b.prefactor) - math.log(a.prefactor)) / dp)
    out = {"x": x, "interval": None,
           "inside": max(a.x_min, b.x_min) <= x <= min(a.x_max, b.x_max)}
    if a.cov is not None and b.cov is not None:
        rng = np.random.default_rng(seed)
        pa = rng.multivariate_normal([math.log(a.prefactor), a.exponent], a.cov, draws)
        pb = rng.multivariate_normal([math.log(b.prefactor), b.exponent], b.cov, draws)
        lx = (pb[:, 0] - pa[:, 0]) / (pa[:, 1] - pb[:, 1])
        lo, mid, hi = np.percentile(lx, [16, 50, 84])
        out["interval"] = (math.exp(lo), math.exp(hi))
        out["median"] = math.exp(mid)
    return out


def bracketed_crossings(x, ta, tb) -> list[float]:
    """x where ta - tb changes sign between neighbouring points, log-log interpolated.

    x (k,) increasing, ta, tb (k,) positive times measured at x.
    """
    out = []
    d = [math.log(p) - math.log(q) for p, q in zip(ta, tb, strict=True)]
    for i in range(len(d) - 1):
        if d[i] == 0:
            out.append(float(x[i]))
        elif d[i] * d[i + 1] < 0:
            w = d[i] / (d[i] - d[i + 1])
            out.append(float(math.exp((1 - w) * math.log(x[i]) + w * math.log(x[i + 1]))))
    if d and d[-1] == 0:
        out.append(float(x[-1]))
    return out
