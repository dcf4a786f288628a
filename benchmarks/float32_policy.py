"""What the float32 policy costs in range width.

``python benchmarks/float32_policy.py [--freqs 1,2.5,4,10,20,240] [--robots 64]``

In float32 the position, velocity and jerk limits are tightened by
``jaxsafe.tolerances.LIMIT_MARGIN`` (twice the solver's float32 tolerance) and the
state is integrated as a double word (``step_compensated``), so that float32
rounding never becomes a violation (``tests/test_precision.py``). This script
measures the price: on states of float32 iiwa rollouts (random and bang-bang
actions), the float32 range against the float64 range at the same state (the
float32 values, exactly), as ``width32 / width64``, per frequency (median, p10, p1,
minimum), and how far the float32 range reaches outside the float64 one
(``outside``, rad/s^2; 0 means it never does). Writes
``benchmarks/results/float32_policy_<machine>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import pathlib

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from throughput import machine  # noqa: E402

import jaxsafe as js  # noqa: E402
from jaxsafe.tolerances import LIMIT_MARGIN  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
# Ratios are rated only where the float64 range is at least this fraction of
# the acceleration span wide: near-point ranges (a joint forced to brake, or
# pressed against a limit) make width ratios meaningless; the absolute loss
# (as a fraction of the acceleration span) is reported over all states.
MIN_RELATIVE_WIDTH = 0.01


def states(freq: float, robots: int, seed: int):
    """States visited by float32 iiwa rollouts (the states a float32 user meets)."""
    dt = np.float32(1.0 / freq)
    limits = js.JointLimits.iiwa7(float(dt)).astype(np.float32)
    steps = int(max(20, min(10 * freq, 400)))
    key = jax.random.PRNGKey(seed)
    half = robots // 2
    rand = jax.random.uniform(key, (steps, half, 7), minval=-1, maxval=1)
    flips = jax.random.bernoulli(jax.random.fold_in(key, 1), min(0.15, 20 / freq),
                                 (steps, robots - half, 7))
    bang = jnp.cumprod(jnp.where(flips, -1.0, 1.0), axis=0)
    z = jnp.zeros((robots, 7), jnp.float32)
    acts = jnp.concatenate([rand, bang], 1).astype(jnp.float32)
    tr = jax.jit(lambda a: js.rollout(limits, dt, z, z, z, a))(acts)
    return limits, dt, tr.pos[1:], tr.vel[1:], tr.acc[1:]


def measure(freq: float, robots: int, seed: int = 0) -> dict:
    limits, dt, pos, vel, acc = states(freq, robots, seed)
    f64 = lambda x: jnp.asarray(x, jnp.float64)
    lo64, hi64 = js.safe_acceleration_range(limits.astype(np.float64), f64(dt),
                                            f64(pos), f64(vel), f64(acc))
    lo32, hi32 = js.safe_acceleration_range(limits, dt, pos, vel, acc)
    lo32, hi32 = (np.asarray(x, np.float64) for x in (lo32, hi32))
    lo64, hi64 = np.asarray(lo64), np.asarray(hi64)
    acc_span = np.asarray(limits.acc_max - limits.acc_min, np.float64)
    w64, w32 = hi64 - lo64, hi32 - lo32
    rated = w64 > MIN_RELATIVE_WIDTH * acc_span
    ratio = w32[rated] / w64[rated]
    loss = np.maximum(w64 - w32, 0.0) / acc_span
    return {"freq": freq, "states": int(w64.size), "rated": int(rated.sum()),
            "median": float(np.median(ratio)), "p10": float(np.percentile(ratio, 10)),
            "p1": float(np.percentile(ratio, 1)), "min": float(ratio.min()),
            "loss_p99": float(np.percentile(loss, 99)), "loss_max": float(loss.max()),
            "outside": float(max((hi32 - hi64).max(), (lo64 - lo32).max(), 0.0))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--freqs", default="1,2.5,4,10,20,240")
    parser.add_argument("--robots", type=int, default=64)
    parser.add_argument("--tag", default=None)
    args = parser.parse_args(argv)
    rows = [measure(float(f), args.robots) for f in args.freqs.split(",")]
    info = machine()
    margin = LIMIT_MARGIN[np.dtype(np.float32)]
    lines = ["# Cost of the float32 policy in range width", "", f"Machine: {info}", "",
             f"float32 limits tightened by LIMIT_MARGIN = {margin:.3e} of the span; width of "
             "the float32 range over the float64 range at the same state, on states of "
             "float32 iiwa rollouts.", "",
             "| freq (Hz) | states (rated) | median | p10 | p1 | min | loss p99 | loss max "
             "| outside float64 (rad/s^2) |",
             "|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['freq']:g} | {r['states']} ({r['rated']}) | {r['median']:.6f} | "
              f"{r['p10']:.6f} | {r['p1']:.6f} | {r['min']:.6f} | {r['loss_p99']:.1e} | "
              f"{r['loss_max']:.1e} | {r['outside']:.2e} |" for r in rows]
    lines += ["", "ratio columns: width32 / width64 where width64 >= 1% of the acceleration "
              "span; loss: (width64 - width32) / acceleration span, all states."]
    text = "\n".join(lines) + "\n"
    print(text)
    tag = args.tag or info["platform"]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"float32_policy_{tag}.md").write_text(text)
    (RESULTS / f"float32_policy_{tag}.json").write_text(json.dumps(
        {"machine": info, "margin": margin, "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
