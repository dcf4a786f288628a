"""Exact safe range of the next acceleration setpoint of one joint: a test oracle.

Slow, dependency-heavy (scipy) and independent of ``jaxsafe``: it exists only to
judge the library's closed-form ranges in tests and benchmarks.

Problem
-------
A joint at a decision step has state ``(p0, v0, a0)``. Between setpoints
``a_k`` and ``a_{k+1}`` the acceleration moves linearly over ``dt``; with
``s in [0, 1]`` the fraction of the interval::

    a(s) = a_k + (a_{k+1} - a_k) s
    v(s) = v_k + dt (a_k s + (a_{k+1} - a_k) s^2 / 2)
    p(s) = p_k + dt v_k s + dt^2 (a_k s^2 / 2 + (a_{k+1} - a_k) s^3 / 6)

The exact range ``[lo, hi]`` is the set of next setpoints ``a_1`` for which
some continuation ``a_2 .. a_N`` keeps every setpoint in
``[acc_min, acc_max]``, every jerk ``(a_{k+1} - a_k) / dt`` in
``[jerk_min, jerk_max]``, velocity and position within their limits at every
instant of every interval, and ends at rest (``a_N = 0``, ``v_N = 0``; resting
at ``p_N`` is then safe forever). The feasible set of setpoint sequences is
convex (``max_s v(s)`` and ``max_s p(s)`` are maxima of affine functions of
the setpoints, ``min_s`` minima), so the set of feasible ``a_1`` is an
interval.

Method
------
A linear program over ``a_0..a_N, v_0..v_N, p_0..p_N`` (``v_k``, ``p_k`` are
affine in the setpoints; they are kept as variables tied by sparse equality
rows, which is the same LP but sparse), solved with
``scipy.optimize.linprog(method="highs")``, maximising / minimising ``a_1``.
Continuous-time limits are imposed by cutting planes: the LP starts with
velocity / position limits at the sample instants ``s in {0, 1/4, 1/2, 3/4, 1}``
of every interval; after each solve the exact extrema of every interval of the
LP solution are computed (velocity where ``a(s)`` crosses 0, position at the
real roots of ``v(s)`` in ``(0, 1)``), and wherever one exceeds its limit by
more than ``tol / 2`` of the span, the limit is added as a linear row at that
instant ``s*`` (for fixed ``s*`` both ``v(s*)`` and ``p(s*)`` are affine in
the variables). Rounds repeat until no violation is left (at most
``max_rounds``, else :class:`ExactRangeError`).

Two details make it converge in a few rounds instead of hundreds:

* Tie-break. Maximising ``a_1`` leaves the continuation free, and the simplex
  returns bang-bang vertices that ride the limits between the cuts, at new
  instants every round. So after each optimisation ``z`` of ``a_1``, a second
  LP keeps ``a_1`` within ``tol * (acc_max - acc_min)`` of ``z`` (inside) and
  minimises the total variation ``sum |a_{k+1} - a_k|``; its smooth
  continuation is what is checked and cut (if that LP is infeasible, the new
  cuts lowered the optimum, and ``a_1`` is optimised again).
* Slack. The LP's velocity and position limits are widened by ``tol / 2`` of
  the span, so that a state with no slack at all (reached by taking an end of
  a range) is not declared infeasible by rounding; see ``recover_slack``.

Guarantees: every cut holds for the exact problem and the limits are only
widened, so every LP relaxes the exact problem and ``[lo, hi]`` is an OUTER
bound of the exact range, wider only by what a violation of the velocity /
position limits by ``tol`` of the span allows. The continuation returned with
``return_sequence=True`` breaks those limits by at most ``tol`` of the span
(``slack + tol / 2`` after a retry), keeps the acceleration and jerk limits up
to the LP's feasibility tolerance (1e-10), and starts within
``tol * (acc_max - acc_min)`` of the end it attains; so the exact end lies
between the continuation's first setpoint and the returned end, up to the
effect of a ``tol``-sized violation.

Rows are independent of the state (the state enters only through the fixed
bounds of ``a_0, v_0, p_0``), so cuts found for one state stay valid for every
other state with the same limits, ``dt`` and horizon: the two ends of one
state share them, and :func:`exact_range_batch` can share them across states
(``share_cuts``; off by default, as the larger LPs cost more than the rounds
saved: measured 0.048 vs 0.075 s per state at 4 Hz).

Cost (2-core x86-64, one process), both ends of one state, on states of
iiwa rollouts: median 0.04-0.06 s, worst about 0.25 s, at 2.5 to 20 Hz
(N = 23-81, 1-14 rounds); about 1.5 s at 240 Hz (N = 811).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import scipy.optimize
import scipy.sparse as sp

__all__ = [
    "ExactRange",
    "ExactRangeError",
    "default_horizon",
    "exact_range",
    "exact_range_batch",
]

_KEYS = ("pos_min", "pos_max", "vel_min", "vel_max", "acc_min", "acc_max",
         "jerk_min", "jerk_max")
_SAMPLES = (0.25, 0.5, 0.75)   # interior sample instants; s = 0, 1 are variable bounds
_MAX_HORIZON = 2000
_IPM_HORIZON = 200             # longer horizons solve the tie-break LP by interior point


class ExactRangeError(RuntimeError):
    """The cutting-plane loop did not converge, or the LP solver failed."""


# --------------------------------------------------------------------------- helpers
def _check_limits(limits: dict) -> dict:
    missing = [k for k in _KEYS if k not in limits]
    if missing:
        raise KeyError(f"limits lacks {missing}")
    lim = {k: float(limits[k]) for k in _KEYS}
    for k, v in lim.items():
        if math.isnan(v):
            raise ValueError(f"limits[{k!r}] is NaN")
        if not k.startswith("pos") and not math.isfinite(v):
            raise ValueError(f"limits[{k!r}] must be finite, got {v}")
    if not lim["pos_min"] < lim["pos_max"]:
        raise ValueError("need pos_min < pos_max")
    for f in ("vel", "acc", "jerk"):
        if not lim[f + "_min"] < 0 < lim[f + "_max"]:
            raise ValueError(f"need {f}_min < 0 < {f}_max")
    return lim


def default_horizon(limits: dict, dt: float) -> int:
    """Number of future intervals ``N`` long enough to come to rest from any state.

    A generous bound on the time to stop: ``4 (vmax - vmin) / min|acc|``
    (velocity swing) ``+ 4 (amax - amin) / min|jerk|`` (acceleration swing)
    ``+ 2 sqrt(pos span / min|acc|)`` (if the position is limited), then
    ``N = ceil(T / dt) + 10``, at most 2000.
    """
    lim = _check_limits(limits)
    acc = min(-lim["acc_min"], lim["acc_max"])
    jerk = min(-lim["jerk_min"], lim["jerk_max"])
    t = (4.0 * (lim["vel_max"] - lim["vel_min"]) / acc
         + 4.0 * (lim["acc_max"] - lim["acc_min"]) / jerk)
    span = lim["pos_max"] - lim["pos_min"]
    if math.isfinite(span):
        t += 2.0 * math.sqrt(span / acc)
    return int(min(math.ceil(t / dt) + 10, _MAX_HORIZON))


def _vel_coef(s):
    """``v(s) = v_k + dt (cva a_k + cvb a_{k+1})``."""
    s = np.asarray(s, float)
    return s - 0.5 * s * s, 0.5 * s * s


def _pos_coef(s):
    """``p(s) = p_k + dt s v_k + dt^2 (cpa a_k + cpb a_{k+1})``."""
    s = np.asarray(s, float)
    s2, s3 = s * s, s * s * s
    return 0.5 * s2 - s3 / 6.0, s3 / 6.0


def _velocity_roots(v, a, b, dt):
    """Roots in ``(0, 1)`` of ``v + dt a s + dt (b - a) s^2 / 2``; NaN where none.

    Returns two arrays (a root may appear in either); the stable pair
    ``q / c2``, ``c0 / q`` is used, with the linear case handled separately.
    """
    c2 = 0.5 * dt * (b - a)
    c1 = dt * a
    c0 = v
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = c1 * c1 - 4.0 * c2 * c0
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        q = -0.5 * (c1 + np.where(c1 >= 0, 1.0, -1.0) * sq)
        scale = np.abs(c0) + np.abs(c1) + np.abs(c2)
        quad = np.abs(c2) > 1e-14 * scale
        r1 = np.where(quad, q / c2, np.where(c1 != 0, -c0 / c1, np.nan))
        r2 = np.where(quad & (q != 0), c0 / q, np.nan)
    r1 = np.where((r1 > 0) & (r1 < 1), r1, np.nan)
    r2 = np.where((r2 > 0) & (r2 < 1), r2, np.nan)
    return r1, r2


# --------------------------------------------------------------------------- the LP
class _Problem:
    """Sparse LP skeleton for fixed limits, ``dt`` and horizon ``N``, plus a cut pool.

    Variables: ``a_0..a_N`` (indices ``0..N``), ``v_0..v_N`` (``N+1..2N+1``)
    and, if the position is limited, ``p_0..p_N`` (``2N+2..3N+2``).
    """

    def __init__(self, lim: dict, dt: float, n: int, tol: float, widen: float):
        self.lim, self.dt, self.n, self.tol = lim, float(dt), int(n), float(tol)
        self.widen = float(widen)
        self.has_pos = math.isfinite(lim["pos_min"]) or math.isfinite(lim["pos_max"])
        self.vspan = lim["vel_max"] - lim["vel_min"]
        pspan = lim["pos_max"] - lim["pos_min"]
        # an infinite span with one finite side: scale the tolerance like the velocity's
        self.pspan = pspan if math.isfinite(pspan) else max(self.vspan * dt, 1.0)
        # the LP's velocity / position limits, widened by `widen` of the span (tol/2
        # normally) so that states with no slack at all (reached by taking an end
        # of a range) stay feasible despite rounding; `violations` cuts wherever
        # these widened limits are exceeded by more than tol/2 of the span.
        wv, wp = self.widen * self.vspan, self.widen * self.pspan
        self.wl = dict(lim, vel_min=lim["vel_min"] - wv, vel_max=lim["vel_max"] + wv,
                       pos_min=lim["pos_min"] - wp, pos_max=lim["pos_max"] + wp)
        n1 = n + 1
        self.ia = np.arange(n1)
        self.iv = n1 + np.arange(n1)
        self.ip = 2 * n1 + np.arange(n1) if self.has_pos else None
        base = (3 if self.has_pos else 2) * n1
        self.it = base + np.arange(n)        # t_k >= |a_{k+1} - a_k|, for the tie-break
        self.nvar = base + n
        self._build_fixed()
        # cut pool, "<=" rows as COO triplets and right-hand sides, one array per batch
        self.cut_rows: list[np.ndarray] = []
        self.cut_cols: list[np.ndarray] = []
        self.cut_vals: list[np.ndarray] = []
        self.cut_rhs: list[np.ndarray] = []
        self.n_cuts = 0
        self.cut_keys: set = set()
        self._add_samples()

    # -- rows -------------------------------------------------------------------
    def _build_fixed(self):
        n, dt = self.n, self.dt
        k = np.arange(n)
        ia, iv = self.ia, self.iv
        # v_{k+1} - v_k - dt/2 a_k - dt/2 a_{k+1} = 0
        rows = [np.repeat(k, 4)]
        cols = [np.stack([iv[k + 1], iv[k], ia[k], ia[k + 1]], 1).ravel()]
        vals = [np.tile([1.0, -1.0, -dt / 2, -dt / 2], n)]
        neq = n
        if self.has_pos:
            ip = self.ip
            # p_{k+1} - p_k - dt v_k - dt^2/3 a_k - dt^2/6 a_{k+1} = 0
            rows.append(n + np.repeat(k, 5))
            cols.append(np.stack([ip[k + 1], ip[k], iv[k], ia[k], ia[k + 1]], 1).ravel())
            vals.append(np.tile([1.0, -1.0, -dt, -dt * dt / 3, -dt * dt / 6], n))
            neq += n
        triplets = (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols)))
        self.A_eq = sp.csr_matrix(triplets, shape=(neq, self.nvar))
        self.b_eq = np.zeros(neq)
        # jerk: a_{k+1} - a_k <= jmax dt ; a_k - a_{k+1} <= -jmin dt
        # and the tie-break's a_{k+1} - a_k - t_k <= 0 ; a_k - a_{k+1} - t_k <= 0
        it = self.it
        r = np.concatenate([np.repeat(k, 2), n + np.repeat(k, 2),
                            2 * n + np.repeat(k, 3), 3 * n + np.repeat(k, 3)])
        pair = np.stack([ia[k + 1], ia[k]], 1).ravel()
        triple = np.stack([ia[k + 1], ia[k], it[k]], 1).ravel()
        c = np.concatenate([pair, pair, triple, triple])
        v = np.concatenate([np.tile([1.0, -1.0], n), np.tile([-1.0, 1.0], n),
                            np.tile([1.0, -1.0, -1.0], n), np.tile([-1.0, 1.0, -1.0], n)])
        self.A_jerk = sp.csr_matrix((v, (r, c)), shape=(4 * n, self.nvar))
        self.b_jerk = np.concatenate([np.full(n, self.lim["jerk_max"] * dt),
                                      np.full(n, -self.lim["jerk_min"] * dt),
                                      np.zeros(2 * n)])

    def _add_cuts(self, kind: str, k: np.ndarray, s: np.ndarray, side: np.ndarray):
        """Add rows "kind(s) of interval k on side (+1: <= max, -1: >= min)"."""
        k = np.asarray(k, int)
        s = np.asarray(s, float)
        side = np.asarray(side, float)
        if k.size == 0:
            return
        dt = self.dt
        rows = self.n_cuts + np.arange(k.size)
        if kind == "v":
            ca, cb = _vel_coef(s)
            cols = np.stack([self.iv[k], self.ia[k], self.ia[k + 1]], 1)
            vals = np.stack([np.ones_like(s), dt * ca, dt * cb], 1)
            hi, lo = self.wl["vel_max"], self.wl["vel_min"]
        else:
            ca, cb = _pos_coef(s)
            cols = np.stack([self.ip[k], self.iv[k], self.ia[k], self.ia[k + 1]], 1)
            vals = np.stack([np.ones_like(s), dt * s, dt * dt * ca, dt * dt * cb], 1)
            hi, lo = self.wl["pos_max"], self.wl["pos_min"]
        vals = vals * side[:, None]
        rhs = np.where(side > 0, hi, -lo)
        self.cut_rows.append(np.repeat(rows, cols.shape[1]))
        self.cut_cols.append(cols.ravel())
        self.cut_vals.append(vals.ravel())
        self.cut_rhs.append(rhs)
        self.n_cuts += k.size

    def _add_samples(self):
        n = self.n
        k = np.repeat(np.arange(n), len(_SAMPLES))
        s = np.tile(np.asarray(_SAMPLES), n)
        for side in (1.0, -1.0):
            self._add_cuts("v", k, s, np.full(k.size, side))
        if self.has_pos:
            for side, bound in ((1.0, "pos_max"), (-1.0, "pos_min")):
                if math.isfinite(self.lim[bound]):
                    self._add_cuts("p", k, s, np.full(k.size, side))

    def _A_ub(self):
        cuts = sp.csr_matrix((np.concatenate(self.cut_vals),
                              (np.concatenate(self.cut_rows), np.concatenate(self.cut_cols))),
                             shape=(self.n_cuts, self.nvar))
        A = sp.vstack([self.A_jerk, cuts], format="csr")
        b = np.concatenate([self.b_jerk] + self.cut_rhs)
        return A, b

    def _bounds(self, p0, v0, a0):
        lim, n = self.wl, self.n
        lb = np.empty(self.nvar)
        ub = np.empty(self.nvar)
        lb[self.ia], ub[self.ia] = lim["acc_min"], lim["acc_max"]
        lb[self.iv], ub[self.iv] = lim["vel_min"], lim["vel_max"]
        lb[self.ia[0]] = ub[self.ia[0]] = a0
        lb[self.ia[n]] = ub[self.ia[n]] = 0.0
        lb[self.iv[0]] = ub[self.iv[0]] = v0
        lb[self.iv[n]] = ub[self.iv[n]] = 0.0
        if self.has_pos:
            lb[self.ip] = lim["pos_min"] if math.isfinite(lim["pos_min"]) else -np.inf
            ub[self.ip] = lim["pos_max"] if math.isfinite(lim["pos_max"]) else np.inf
            lb[self.ip[0]] = ub[self.ip[0]] = p0
        lb[self.it], ub[self.it] = 0.0, np.inf
        return np.stack([lb, ub], 1)

    # -- exact check --------------------------------------------------------------
    def violations(self, x):
        """Add cuts at the exact extrema of ``x`` that break a limit by > tol*span.

        Violations are measured against the LP's widened limits, threshold tol/2
        of the span. Returns the number of cuts added and the worst excess over
        the widened limits, as a fraction of the span.
        """
        lim, dt, n = self.wl, self.dt, self.n
        tol = 0.5 * self.tol
        a = x[self.ia]
        v = x[self.iv]
        ak, bk, vk = a[:-1], a[1:], v[:-1]
        k = np.arange(n)
        added = 0
        worst = 0.0
        # velocity: extremum where a(s) crosses zero
        cross = ((ak > 0) & (bk < 0)) | ((ak < 0) & (bk > 0))
        kc = k[cross]
        s = ak[cross] / (ak[cross] - bk[cross])
        ca, cb = _vel_coef(s)
        vs = vk[cross] + dt * (ca * ak[cross] + cb * bk[cross])
        for side, excess in ((1.0, (vs - lim["vel_max"]) / self.vspan),
                             (-1.0, (lim["vel_min"] - vs) / self.vspan)):
            if excess.size:
                worst = max(worst, float(excess.max()))
            bad = excess > tol
            added += self._new_cuts("v", kc[bad], s[bad], side)
        if self.has_pos:
            pk = x[self.ip][:-1]
            for r in _velocity_roots(vk, ak, bk, dt):
                ok = ~np.isnan(r)
                kr, sr = k[ok], r[ok]
                ca, cb = _pos_coef(sr)
                ps = pk[ok] + dt * sr * vk[ok] + dt * dt * (ca * ak[ok] + cb * bk[ok])
                for side, bound in ((1.0, "pos_max"), (-1.0, "pos_min")):
                    if not math.isfinite(lim[bound]) or ps.size == 0:
                        continue
                    excess = side * (ps - lim[bound]) / self.pspan
                    worst = max(worst, float(excess.max()))
                    bad = excess > tol
                    added += self._new_cuts("p", kr[bad], sr[bad], side)
        return added, worst

    def _new_cuts(self, kind, k, s, side):
        if k.size == 0:
            return 0
        keep = []
        for i, (kk, ss) in enumerate(zip(k.tolist(), s.tolist(), strict=True)):
            key = (kind, kk, side, round(ss, 13))
            if key not in self.cut_keys:
                self.cut_keys.add(key)
                keep.append(i)
        if not keep:
            return 0
        keep = np.asarray(keep)
        self._add_cuts(kind, k[keep], s[keep], np.full(keep.size, side))
        return keep.size

    # -- solve ------------------------------------------------------------------
    def _solve(self, c, bounds, options, method="highs"):
        A, b = self._A_ub()
        for opts in _lp_retries(options):
            res = scipy.optimize.linprog(c, A_ub=A, b_ub=b, A_eq=self.A_eq, b_eq=self.b_eq,
                                         bounds=bounds, method=method, options=opts)
            if res.status in (0, 2):
                return res
        raise ExactRangeError(f"linprog failed: status {res.status}: {res.message}")

    def optimise(self, p0, v0, a0, sense, max_rounds, options):
        """Max (sense=-1) or min (sense=+1) of ``a_1``; returns (z, x, rounds, worst) or None.

        Each round: (A) optimise ``a_1`` under the current cuts, giving ``z``;
        if its solution breaks no limit by more than ``tol`` it is returned.
        Else cut, then (B) fix ``a_1 = z`` and minimise the total variation
        ``sum |a_{k+1} - a_k|`` of the continuation: the objective of (A) leaves
        the continuation free, and the simplex then returns bang-bang vertices
        that ride the limits between the cuts, which the cuts chase for
        hundreds of rounds; (B)'s continuation is smooth and converges in few.
        If (B)'s solution breaks no limit, ``z`` is returned with it; if (B) is
        infeasible, the new cuts lowered the optimum: back to (A).
        """
        c_a = np.zeros(self.nvar)
        c_a[self.ia[1]] = sense
        c_b = np.zeros(self.nvar)
        c_b[self.it] = 1.0
        bounds = self._bounds(p0, v0, a0)
        delta = self.tol * (self.lim["acc_max"] - self.lim["acc_min"])
        # the tie-break LP is slow for dual simplex on long horizons (11k pivots at
        # N = 811, 1.7 s); the interior-point method (with crossover) takes 0.3 s
        tv_method = "highs" if self.n <= _IPM_HORIZON else "highs-ipm"
        worst = float("nan")
        need_a = True
        z = None
        rounds = 0
        while True:
            rounds += 1
            if rounds > max_rounds:
                raise ExactRangeError(f"cutting planes did not converge in {max_rounds} rounds "
                                      f"(worst violation {worst:.3g} of span)")
            if need_a:
                res = self._solve(c_a, bounds, options)
                if res.status == 2:     # infeasible: the state cannot be brought to rest safely
                    return None
                z = float(res.x[self.ia[1]])
                added, worst = self.violations(res.x)
                if added == 0:
                    break
            fixed = bounds.copy()
            # a1 within delta of z, on the inner side: fixing a1 = z exactly leaves a
            # slice so thin that HiGHS often calls it infeasible
            fixed[self.ia[1]] = (z - delta, z) if sense < 0 else (z, z + delta)
            res = self._solve(c_b, fixed, options, tv_method)
            if res.status == 2:
                need_a = True
                continue
            added, worst = self.violations(res.x)
            need_a = False
            if added == 0:
                break
        if worst > 0.5 * self.tol:
            raise ExactRangeError(
                f"violation {worst:.3g} of span persists at an existing cut "
                "(LP feasibility tolerance too loose for tol?)")
        return z, res.x, rounds, worst


_LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


def _lp_retries(options: dict) -> list[dict]:
    """``options``, then without presolve, then also at 1e-9 feasibility.

    On 1 Hz horizons HiGHS ended 14 of 60 tightness states with model status
    "Unknown" (linprog status 4); without presolve, or at a 1e-9 feasibility
    tolerance, it solved 11 of them, and where several settings solved a
    state the ranges agreed to 1e-9 rad/s^2. The looser LP tolerance does not
    loosen the oracle: every solution it returns must still pass the exact
    continuous-time check of the cutting planes (worst excess <= tol / 2).
    """
    no_presolve = {**options, "presolve": False}
    looser = {**no_presolve, "primal_feasibility_tolerance": 1e-9,
              "dual_feasibility_tolerance": 1e-9}
    return [options, no_presolve, looser]


class ExactRange(NamedTuple):
    """Result of :func:`exact_range` with ``return_sequence=True``.

    ``seq_lo`` / ``seq_hi``: setpoints ``a_1..a_N`` of a safe continuation
    (to the tolerances) for that end: ``seq[0]`` lies within
    ``tol * (acc_max - acc_min)`` of the end, on the inner side, and
    ``seq[-1] = 0``; ``None`` if no setpoint is safe. ``slack``: the fraction
    of the span by which the LP's velocity and position limits were widened (``tol / 2`` unless the
    state needed more, see ``recover_slack``); the continuations break no
    limit by more than ``slack + tol / 2`` of its span. ``rounds``: LP rounds
    (max, min).
    """

    lo: float
    hi: float
    seq_lo: np.ndarray | None
    seq_hi: np.ndarray | None
    slack: float
    rounds: tuple


class _Oracle:
    """Problems for one ``(limits, dt, horizon, tol)``, one per slack level, cuts kept."""

    def __init__(self, lim, dt, n, tol, recover_slack, max_rounds):
        if not tol > 0:
            raise ValueError(f"tol must be > 0, got {tol!r}")
        self.lim, self.dt, self.n, self.tol = lim, dt, n, tol
        self.max_rounds = max_rounds
        w = 0.5 * tol
        self.levels = [w]
        while w * 10.0 <= recover_slack * (1 + 1e-12):
            w *= 10.0
            self.levels.append(w)
        self.problems: dict = {}

    def problem(self, widen):
        if widen not in self.problems:
            self.problems[widen] = _Problem(self.lim, self.dt, self.n, self.tol, widen)
        return self.problems[widen]

    def range(self, p0, v0, a0) -> ExactRange:
        nan = float("nan")
        for widen in self.levels:
            prob = self.problem(widen)
            out_hi = prob.optimise(p0, v0, a0, -1.0, self.max_rounds, _LP_OPTIONS)
            if out_hi is not None:
                break
        else:
            return ExactRange(nan, nan, None, None, nan, ())
        out_lo = prob.optimise(p0, v0, a0, 1.0, self.max_rounds, _LP_OPTIONS)
        if out_lo is None:
            # the cuts found for hi made the LP infeasible: up to the tolerances the
            # safe set is the single point hi (a state with no slack)
            out_lo = out_hi
        lo, hi = out_lo[0], out_hi[0]
        if lo > hi:      # a point range, the two ends off by rounding
            lo = hi = 0.5 * (lo + hi)
        ia = prob.ia[1:]
        return ExactRange(lo, hi, out_lo[1][ia].copy(), out_hi[1][ia].copy(), widen,
                          (out_hi[2], out_lo[2]))


def _setup(limits, dt, horizon):
    lim = _check_limits(limits)
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    n = default_horizon(lim, dt) if horizon is None else int(horizon)
    if n < 2:
        raise ValueError(f"horizon must be >= 2, got {horizon!r}")
    return lim, dt, n


# --------------------------------------------------------------------------- public API
def exact_range(limits: dict, dt: float, p0: float, v0: float, a0: float,
                horizon: int | None = None, tol: float = 1e-9, *,
                return_sequence: bool = False, recover_slack: float = 1e-6,
                max_rounds: int = 200):
    """Smallest and largest safe next setpoint ``a_1`` from state ``(p0, v0, a0)``.

    Args:
      limits: dict with float keys ``pos_min, pos_max`` (may be -inf / +inf),
        ``vel_min, vel_max, acc_min, acc_max, jerk_min, jerk_max`` (each pair
        with ``min < 0 < max``).
      dt: time between decision steps (s).
      p0, v0, a0: the current state; ``a0`` is the current setpoint.
      horizon: number ``N`` of future intervals before the joint must rest
        (``a_N = v_N = 0``); default :func:`default_horizon`.
      tol: accepted continuous-time violation of the velocity and position
        limits, as a fraction of the limit's span (of the velocity span, or the
        position span; with a one-sided position limit ``max(span_v dt, 1)``).
      return_sequence: return an :class:`ExactRange` with the continuations.
      recover_slack: a state for which the LP is infeasible is retried with the
        velocity and position limits widened by ``5 tol, 50 tol, ...`` of the
        span, up to this fraction, before it is declared unrecoverable. States
        reached by taking an end of a range have no slack at all, and the ends
        are outer bounds (below), so the next state can be infeasible by a
        rounding-sized amount; ``0`` turns the retries off. The widening
        used is ``ExactRange.slack``.
      max_rounds: cutting-plane rounds per LP before :class:`ExactRangeError`.

    Returns:
      ``(lo, hi)`` (an :class:`ExactRange` with ``return_sequence``);
      ``(nan, nan)`` if no ``a_1`` is safe. The ends are an OUTER bound of the
      exact range: every LP relaxes the exact problem (limits at finitely many
      instants, widened by ``tol / 2``), so its optimum is at least as wide,
      and the continuation attaining each end breaks no limit by more than
      ``tol`` of the span: the ends are exact up to what such violations allow.

    Raises:
      ExactRangeError: the LP solver failed or the cuts did not converge.
    """
    lim, dt, n = _setup(limits, dt, horizon)
    result = _Oracle(lim, dt, n, tol, recover_slack, max_rounds).range(
        float(p0), float(v0), float(a0))
    return result if return_sequence else (result.lo, result.hi)


def exact_range_batch(limits: dict, dt: float, states, horizon: int | None = None,
                      tol: float = 1e-9, *, recover_slack: float = 1e-6,
                      max_rounds: int = 200, share_cuts: bool = False):
    """:func:`exact_range` for each ``(p, v, a)`` in ``states``; returns ``(lo, hi)`` arrays.

    States that no setpoint keeps safe give NaN in both arrays. With
    ``share_cuts`` the cuts found for earlier states seed the later ones (a cut
    holds for every state with these limits, ``dt`` and horizon); that saves
    rounds but makes every LP larger, and was slower on iiwa rollouts.
    """
    lim, dt, n = _setup(limits, dt, horizon)
    states = np.asarray(states, float).reshape(-1, 3)
    lo = np.empty(len(states))
    hi = np.empty(len(states))
    oracle = _Oracle(lim, dt, n, tol, recover_slack, max_rounds)
    for i, (p0, v0, a0) in enumerate(states):
        if not share_cuts and i:
            oracle = _Oracle(lim, dt, n, tol, recover_slack, max_rounds)
        r = oracle.range(p0, v0, a0)
        lo[i], hi[i] = r.lo, r.hi
    return lo, hi
