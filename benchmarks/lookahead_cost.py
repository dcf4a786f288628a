"""Cost of the lookahead range against the base range, in the same run.

``python benchmarks/lookahead_cost.py [--freqs 1,2.5] [--batch 512]``

Times ``jaxsafe.lookahead_acceleration_range`` and
``jaxsafe.safe_acceleration_range`` (both jitted, float64, the lookahead's
only dtype) on the same reachable iiwa states (from a random rollout), per
frequency: the first call (compile and run) and the steady call time, and
their ratio. Prints a table and writes
``benchmarks/results/lookahead_cost_<machine>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import time

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
from throughput import RESULTS, calls_per_second, machine, reachable_states  # noqa: E402

import jaxsafe as js  # noqa: E402

RANGES = {"base": js.safe_acceleration_range, "lookahead": js.lookahead_acceleration_range}


def time_range(name: str, freq: float, states) -> dict:
    """First-call and steady seconds per call of one range on ``states``."""
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    p, v, a = (jnp.asarray(x, jnp.float64) for x in states)
    fn = jax.jit(lambda p, v, a: RANGES[name](limits, dt, p, v, a))
    start = time.perf_counter()
    jax.block_until_ready(fn(p, v, a))
    first = time.perf_counter() - start
    return {"range": name, "freq": freq, "first_call_s": first,
            "call_s": 1.0 / calls_per_second(fn, p, v, a)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--freqs", default="1,2.5")
    parser.add_argument("--batch", type=int, default=512, help="7-joint states per call")
    parser.add_argument("--tag", default=None, help="results file suffix (default: machine)")
    args = parser.parse_args(argv)
    info = machine()
    tag = args.tag or info["platform"]
    rows = []
    for freq in (float(f) for f in args.freqs.split(",")):
        states = reachable_states(freq, args.batch)
        for name in RANGES:
            rows.append(time_range(name, freq, states))
            r = rows[-1]
            print(f"  {freq:g} Hz {name}: first call {r['first_call_s']:.1f} s, "
                  f"{1e3 * r['call_s']:.2f} ms per call", flush=True)
    text = report(args.batch, info, rows)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"lookahead_cost_{tag}.md").write_text(text)
    (RESULTS / f"lookahead_cost_{tag}.json").write_text(json.dumps(
        {"machine": info, "batch": args.batch, "rows": rows}, indent=2))
    print(text)
    return 0


def report(batch: int, info: dict, rows) -> str:
    """The results table, as Markdown: one line per frequency."""
    lines = [f"# Lookahead range against the base range ({batch} x 7 iiwa states, float64)", "",
             f"Machine: {info}", "",
             "| freq | base ms/call | lookahead ms/call | ratio | base first call s "
             "| lookahead first call s |", "|---|---|---|---|---|---|"]
    by = {(r["freq"], r["range"]): r for r in rows}
    for freq in sorted({r["freq"] for r in rows}):
        b, la = by[(freq, "base")], by[(freq, "lookahead")]
        lines.append(f"| {freq:g} Hz | {1e3 * b['call_s']:.2f} | {1e3 * la['call_s']:.1f} "
                     f"| {la['call_s'] / b['call_s']:.0f} | {b['first_call_s']:.1f} "
                     f"| {la['first_call_s']:.1f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
