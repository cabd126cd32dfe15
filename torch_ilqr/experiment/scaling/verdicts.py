"""The scaling report's analyses: the timed series, their power-law fits, the break-even n of
FOM against reduce-then-solve, and the largest n within a time limit."""

from __future__ import annotations

import statistics
from dataclasses import dataclass

from torch_ilqr.experiment.scaling.fitting import (
    PowerFit,
    bracketed_crossings,
    crossing,
    power_law_fit,
)
from torch_ilqr.experiment.scaling.measure import KINDS
from torch_ilqr.experiment.scaling.points import CLOCKS, LABELS


@dataclass(frozen=True)
class Series:
    """A timing of one path: the record field ``stem`` + the clock's suffix (``_s`` wall,
    ``_cpu_s`` CPU); ``complete``: only where the path ran to convergence."""

    kind: str
    stem: str
    complete: bool
    label: str

    def field(self, clock: str) -> str:
        return self.stem + CLOCKS[clock]


def _series() -> dict[str, Series]:
    out = {"fom_per_iteration": Series("fom", "per_iteration", False, "FOM iLQR, per iteration"),
           "fom_total": Series("fom", "path", True, "FOM iLQR, to convergence")}
    for kind, gramians in (("bt", "Lyapunov"), ("lqgbt", "Riccati")):
        name = LABELS[kind]
        out.update({
            f"{kind}_setup": Series(kind, "setup", False, f"{name} set-up ({gramians} + SVD)"),
            f"{kind}_rom_per_iteration": Series(kind, "per_iteration", False,
                                                f"ROM iLQR ({name}), per iteration"),
            f"{kind}_rom_total": Series(kind, "solve", True,
                                        f"ROM iLQR ({name}), to convergence"),
            f"{kind}_path": Series(kind, "path", True,
                                   f"{name} path: set-up + projection + ROM iLQR")})
    return out


SERIES = _series()
MEMORY = {kind: f"{LABELS[kind]} path peak RSS" for kind in KINDS}
# the thesis's statements (or the textbook count where it states none), per axis and series
CLAIMS = {
    "n": {"fom_per_iteration": "n^2.4 (Sec. 2.2.1); \"quadratic\" (Sec. 1.2.1)",
          "bt_rom_per_iteration": "n^0 (r fixed)", "lqgbt_rom_per_iteration": "n^0 (r fixed)",
          "bt_setup": "– (dense Lyapunov: n^3)", "lqgbt_setup": "– (dense Riccati: n^3)"},
    "N": {"fom_per_iteration": "N^1", "bt_rom_per_iteration": "N^1",
          "lqgbt_rom_per_iteration": "N^1",
          "fom_total": "N^1 to N^2 (1 to O(N) iterations, Secs. 2.2.1, 2.4.2)"},
    "B": {"bt_rom_per_iteration": "– (B^1 for B separate solves)"},
}


def value(row, kind: str, key: str, complete: bool = False):
    rec = row.get(kind)
    if rec is None or rec.get(key) is None:
        return None
    if complete and not rec["complete"]:
        return None
    return rec[key]


def series(rows, x: str, name: str, clock: str = "wall") -> tuple[list[float], list[float]]:
    """(x values, times) of a SERIES name, or (x, GB) of a MEMORY kind; positive values only."""
    if name in MEMORY:
        pts = [(r[x], value(r, name, "peak_rss_gb")) for r in rows]
    else:
        sr = SERIES[name]
        pts = [(r[x], value(r, sr.kind, sr.field(clock), sr.complete)) for r in rows]
    pts = [(a, b) for a, b in pts if b is not None and b > 0]
    return [a for a, _ in pts], [b for _, b in pts]


def fits_for(rows, x: str, names, clock: str = "wall") -> dict:
    """Fits of each series over all its points ("all"), its 3 largest x ("largest_3", with 4+
    points) and its last two ("last_2": the local exponent, with 3+ points)."""
    out = {}
    for name in names:
        xs, ts = series(rows, x, name, clock)
        if len(set(xs)) < 2:
            continue
        entry = {"all": power_law_fit(xs, ts)}
        if len(xs) > 3:
            entry["largest_3"] = power_law_fit(xs[-3:], ts[-3:])
        if len(xs) > 2:
            entry["last_2"] = power_law_fit(xs[-2:], ts[-2:])
        out[name] = entry
    return out


def break_even(rows, fits: dict, clock: str = "wall") -> dict:
    """FOM iLQR to convergence against each reduce-then-solve path (set-up included): the
    speed-up at each n where both converged, crossings between measured points, and where
    the power-law fits of the two totals cross (with its 68 % interval)."""
    out = {}
    key = "path" + CLOCKS[clock]
    for kind in ("bt", "lqgbt"):
        both = [r for r in rows if value(r, "fom", key, True) and value(r, kind, key, True)]
        ns = [r["n"] for r in both]
        tf = [r["fom"][key] for r in both]
        tr = [r[kind][key] for r in both]
        entry = {"n": ns, "fom_s": tf, "rom_path_s": tr,
                 "speedup": [a / b for a, b in zip(tf, tr, strict=True)],
                 "measured_crossings": bracketed_crossings(ns, tf, tr) if ns else []}
        if "fom_total" in fits and f"{kind}_path" in fits:
            entry["fit_crossing"] = crossing(fits["fom_total"]["all"], fits[f"{kind}_path"]["all"])
        out[kind] = entry
    return out


def largest_n(rows, fits: dict, limit: float) -> dict:
    """Per path: the largest measured n at which every run converged within ``limit`` wall
    seconds (model assembly included), the larger n where some or none did (and why), and the
    n at which each clock's fitted time reaches the limit (``fitted_n_at_limit``)."""
    out = {}
    for kind in KINDS:
        ok, not_ok = [], []
        for r in rows:
            rec = r.get(kind)
            if rec is None or rec["runs"] == 0:
                continue
            total = (rec.get("build_s") or 0) + (rec.get("path_s") or 0)
            made_it = rec["complete"] and not rec["stopped"] and total <= limit
            (ok if made_it else not_ok).append((r["n"], rec, total))
        best = max((n for n, _, _ in ok), default=None)
        above = [(n, rec, t) for n, rec, t in not_ok if best is None or n > best]
        entry = {"largest_ok": best, "smallest_not_ok": min((n for n, _, _ in above),
                                                            default=None),
                 "not_ok": {n: {"converged_runs": rec["complete_runs"], "runs": rec["runs"],
                                "converged_total_s": t if rec["complete"] else None,
                                "stopped": rec["stopped"], "peak_rss_gb": rec["peak_rss_gb"]}
                            for n, rec, t in above}}
        for clock, by_clock in fits.items():
            n_fit = fitted_n_at_limit(rows, by_clock, kind, limit, clock)
            if n_fit is not None:
                entry[f"fitted_n_at_limit_{clock}"] = n_fit
        out[kind] = entry
    return out


def _asymptotic(entry: dict) -> PowerFit:
    return entry.get("largest_3", entry["all"])


def fitted_n_at_limit(rows, fits: dict, kind: str, limit: float, clock: str) -> float | None:
    """The n at which a path's fitted time reaches ``limit`` (an extrapolation).

    FOM: the fit of its time to convergence (over the 3 largest n when there are more).  A
    ROM path: its set-up's fit (likewise) plus the median of the rest of the path (projection
    + ROM iLQR, nearly independent of n); None when that rest alone exceeds the limit.
    """
    if kind == "fom":
        return _asymptotic(fits["fom_total"]).solve_for(limit) if "fom_total" in fits else None
    if f"{kind}_setup" not in fits:
        return None
    suffix = CLOCKS[clock]
    rest = [r[kind]["path" + suffix] - r[kind]["setup" + suffix] for r in rows
            if value(r, kind, "path" + suffix, True) and value(r, kind, "setup" + suffix)]
    if not rest or statistics.median(rest) >= limit:
        return None
    return _asymptotic(fits[f"{kind}_setup"]).solve_for(limit - statistics.median(rest))
