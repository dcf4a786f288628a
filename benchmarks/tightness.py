"""Range width over exact width, per frequency, on states of our own rollouts.

``python benchmarks/tightness.py [--states 60] [--freqs 1,2.5,4,10,20,120]
[--lookahead | --chatter | --tight] [--tag T]``

States come from random-action and bang-bang rollouts of the iiwa through
jaxsafe's own range (float64). For each sampled (state, joint) the exact range
is computed by the LP oracle in ``tests/oracle.py`` (an outer bound of the
exact set, see its docstring). Reports median, 10th percentile and minimum of
``(hi - lo) / (hi_exact - lo_exact)`` (``--lookahead``: of
``jaxsafe.lookahead_acceleration_range`` on the same states; ``--chatter``: of
``jaxsafe.chatter_acceleration_range`` on states of its own rollouts, with the
base range's ratio on those states beside it; ``--tight``: of
``jaxsafe.tight_acceleration_range``, likewise) and the largest amount by which either
end lies outside the exact range (should be 0 up to the oracle's tolerance).
Also splits the rated states by how the exact ends are reached (the
"smooth" columns, :func:`alternations`): the certificates of ``jaxsafe.certificates``
cross zero at most once, and the width they miss comes from ends that need
a continuation changing sign more often. Writes
``benchmarks/results/tightness.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()
ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from oracle import ExactRangeError, exact_range  # noqa: E402
from throughput import machine  # noqa: E402

import jaxsafe as js  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
MIN_EXACT_WIDTH = 1e-6  # rad/s^2: states with a (near) point range are not rated
# The oracle's ends are an outer bound, wider by what a violation of ``tol`` of
# the span allows (its docstring). Pressed against a position limit at full
# braking, that slack alone gives widths of 3e-6 to 4e-4 rad/s^2 on a point
# range (20 and 120 Hz). Below SLACK_CHECK_WIDTH the state is re-solved at
# ORACLE_TOL / factor, for the first factor of SLACK_CHECK_FACTORS the oracle
# solves: a width that shrinks by more than half that factor (or an oracle that
# needed its recovery slack, i.e. the state has no slack at all) came from the
# tolerance, and the state is counted as a point. At tol 1e-11, below the LP
# solver's own feasibility tolerance (1e-10), HiGHS fails on most of the
# chatter range's near-point 1 Hz states (status 15, or a violation that
# persists at a cut; 17 of 60 in session 45), which solve at 1e-10 with their
# width unchanged to 3 digits; hence the second, coarser factor. At 1e-10 a
# width that came from the tolerance may shrink by less than 5x and count as
# a narrow range instead of a point: a rating that errs low, never high.
ORACLE_TOL = 1e-9
SLACK_CHECK_WIDTH = 1e-2  # rad/s^2
SLACK_CHECK_FACTORS = (100.0, 10.0)


def sample_states(freq: float, n: int, seed: int, safe_range=None):
    """``(limits, [(joint, pos, vel, acc), ...])``: ``n`` states of iiwa
    rollouts through ``safe_range`` (a ``*_with_status`` range function;
    ``None``, the base range)."""
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    batch, steps = 16, int(max(8, min(10 * freq, 600)))
    key = jax.random.PRNGKey(seed)
    rand = jax.random.uniform(key, (steps, batch // 2, 7), minval=-1, maxval=1)
    flips = jax.random.bernoulli(jax.random.fold_in(key, 1), 0.15, (steps, batch // 2, 7))
    bang = jnp.cumprod(jnp.where(flips, -1.0, 1.0), axis=0)
    z = jnp.zeros((batch, 7))
    kw = {} if safe_range is None else {"safe_range": safe_range}
    tr = jax.jit(lambda a: js.rollout(limits, dt, z, z, z, a, **kw))(
        jnp.concatenate([rand, bang], 1))
    rng = np.random.default_rng(seed)
    t = rng.integers(1, steps, n)
    b = rng.integers(0, batch, n)
    j = rng.integers(0, 7, n)
    return limits, [(int(jj), float(tr.pos[tt, bb, jj]), float(tr.vel[tt, bb, jj]),
                     float(tr.acc[tt, bb, jj])) for tt, bb, jj in zip(t, b, j)]


def _oracle_point(lim: dict, dt: float, p, v, a, exact) -> bool:
    """True if the exact range is a point: the oracle's width ``exact`` (an
    :class:`ExactRange`) at this state is its own tolerance (see above)."""
    width = exact.hi - exact.lo
    if not np.isfinite(width) or width < MIN_EXACT_WIDTH:
        return True
    if width >= SLACK_CHECK_WIDTH:
        return False
    if exact.slack > 0.5 * ORACLE_TOL:  # needed recovery slack: none at all
        return True
    for k, factor in enumerate(SLACK_CHECK_FACTORS):
        try:
            fine = exact_range(lim, dt, p, v, a, tol=ORACLE_TOL / factor)
        except ExactRangeError:  # too fine for the LP solver: the next factor
            if k == len(SLACK_CHECK_FACTORS) - 1:
                raise
            continue
        return fine[1] - fine[0] < width * 2.0 / factor


# How the exact ends are reached: sign alternations of the oracle's continuation
# (its tie-break is the least total variation, so fewer is not possible there
# without more variation) over its first ALTERNATION_STEPS setpoints, counting
# setpoints above ALTERNATION_FLOOR of acc_max only (smaller ones are the slow
# drift of a continuation coming to rest, such as a hold at -0.02 rad/s^2).
# jaxsafe's certificates cross zero at most once before they rest; an end that
# needs two or more alternations (an overshooting return, or chattering at the
# jerk limit, which 1 Hz is full of) is beyond them.
ALTERNATION_STEPS = 15
ALTERNATION_FLOOR = 0.05


def alternations(seq, acc_max: float) -> int:
    """Sign alternations of the setpoints ``seq[:ALTERNATION_STEPS]`` above the floor."""
    s = np.asarray(seq, float)[:ALTERNATION_STEPS]
    big = s[np.abs(s) > ALTERNATION_FLOOR * acc_max]
    return int(np.sum(np.sign(big[1:]) != np.sign(big[:-1])))


RANGES = {"base": js.safe_acceleration_range, "lookahead": js.lookahead_acceleration_range,
          "chatter": js.chatter_acceleration_range, "tight": js.tight_acceleration_range}
# Ranges rated on their own rollouts (with the base range on the same states).
OWN_ROLLOUTS = {"chatter": js.chatter_acceleration_range_with_status,
                "tight": js.tight_acceleration_range_with_status}
# The report's name for each range, and what it adds to the note on chattering
# continuations.
LABELS = {"base": "range", "lookahead": "lookahead range", "chatter": "chatter range",
          "tight": "tight range"}
CHATTER_NOTES = {"chatter": " (the chatter range's does).",
                 "tight": " (the chatter range's does; the tight range takes it where dt >= "
                          f"{js.tight.CHATTER_MIN_DT:g} s)."}


def rate(freq: float, n: int, seed: int = 0, which: str = "base") -> dict:
    """Width ratios of range ``which`` (a key of :data:`RANGES`) at ``freq``;
    for ``chatter`` and ``tight`` on states of its own rollouts, with the
    base range's ratios on those states (``base_median``, ``base_p10``)."""
    dt = 1.0 / freq
    own = OWN_ROLLOUTS.get(which)
    limits, states = sample_states(freq, n, seed, safe_range=own)
    ratios, base_ratios, outside, failed, points = [], [], 0.0, 0, 0
    smooth = []  # per rated state: both exact ends need at most one alternation
    for j, p, v, a in states:
        lim = {k: float(np.asarray(val)[j]) for k, val in vars(limits).items()}
        try:
            exact = exact_range(lim, dt, p, v, a, tol=ORACLE_TOL, return_sequence=True)
            if _oracle_point(lim, dt, p, v, a, exact):
                points += 1
                continue
        except ExactRangeError:  # the LP solver gave up on this state
            failed += 1
            continue
        state = (np.full(7, p), np.full(7, v), np.full(7, a))
        lo, hi = (float(x[j]) for x in RANGES[which](limits, dt, *state))
        ratios.append((hi - lo) / (exact.hi - exact.lo))
        if own is not None:
            blo, bhi = (float(x[j]) for x in js.safe_acceleration_range(limits, dt, *state))
            base_ratios.append((bhi - blo) / (exact.hi - exact.lo))
        outside = max(outside, hi - exact.hi, exact.lo - lo)
        smooth.append(max(alternations(exact.seq_lo, lim["acc_max"]),
                          alternations(exact.seq_hi, lim["acc_max"])) <= 1)
    r = np.asarray(ratios)
    rs = r[np.asarray(smooth, bool)]
    base = {"base_median": float(np.median(base_ratios)),
            "base_p10": float(np.percentile(base_ratios, 10))} if base_ratios else {}
    return {**base, "freq": freq, "rated": int(r.size), "oracle_failed": failed, "points": points,
            "median": float(np.median(r)),
            "p10": float(np.percentile(r, 10)), "min": float(r.min()),
            "max_outside_exact": float(outside),
            "smooth_share": float(np.mean(smooth)),
            "smooth_median": float(np.median(rs)) if rs.size else None,
            "smooth_p10": float(np.percentile(rs, 10)) if rs.size else None}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--states", type=int, default=60)
    parser.add_argument("--freqs", default="1,2.5,4,10,20,120")
    other = parser.add_mutually_exclusive_group()
    other.add_argument("--lookahead", action="store_true",
                       help="rate jaxsafe.lookahead_acceleration_range instead")
    other.add_argument("--chatter", action="store_true",
                       help="rate jaxsafe.chatter_acceleration_range, on its own rollouts")
    other.add_argument("--tight", action="store_true",
                       help="rate jaxsafe.tight_acceleration_range (chatter range at long "
                            "steps, base range at short ones), on its own rollouts")
    parser.add_argument("--tag", default=None,
                        help="write tightness_TAG.md/.json (split long runs over processes)")
    args = parser.parse_args(argv)
    which = next((name for name in ("lookahead", "chatter", "tight") if getattr(args, name)),
                 "base")
    rows = []
    for f in (float(x) for x in args.freqs.split(",")):
        start = time.perf_counter()
        rows.append(rate(f, args.states, which=which))
        rows[-1]["seconds"] = time.perf_counter() - start
        print(rows[-1], flush=True)
    what = LABELS[which]
    lines = [f"# Tightness: jaxsafe {what} width / exact width (iiwa, own rollouts)", "",
             f"Machine: {machine()}", "",
             "Not rated: states whose exact range is a point (the oracle's width there is",
             "its own tolerance; see SLACK_CHECK_WIDTH), and states the oracle failed on.",
             "Smooth: rated states whose two exact ends are both reached by a continuation",
             f"with at most one sign alternation (first {ALTERNATION_STEPS} setpoints above "
             f"{ALTERNATION_FLOOR:g} a_max,",
             "the oracle's least-variation continuation); the rest need an overshooting or",
             "chattering continuation, which the base range's certificates do not include"
             + CHATTER_NOTES.get(which, "."), "",
             "| freq Hz | rated | point | oracle failed | median | p10 | min "
             "| max outside exact (rad/s^2) | smooth share | smooth median | smooth p10 |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    def fmt(x):
        return "-" if x is None else f"{x:.4f}"

    for r in rows:
        lines.append(f"| {r['freq']:g} | {r['rated']} | {r['points']} | {r['oracle_failed']} | "
                     f"{r['median']:.4f} | {r['p10']:.4f} | "
                     f"{r['min']:.4f} | {r['max_outside_exact']:.2e} | "
                     f"{r['smooth_share']:.2f} | {fmt(r['smooth_median'])} | "
                     f"{fmt(r['smooth_p10'])} |")
    if which in OWN_ROLLOUTS:
        lines += ["", "The base range (jaxsafe.safe_acceleration_range) on the same states "
                  f"(the {what}'s rollouts):", "", "| freq Hz | base median | base p10 |",
                  "|---|---|---|"]
        lines += [f"| {r['freq']:g} | {r['base_median']:.4f} | {r['base_p10']:.4f} |"
                  for r in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    name = f"tightness_{args.tag}" if args.tag else "tightness"
    (RESULTS / f"{name}.md").write_text(text)
    (RESULTS / f"{name}.json").write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
