"""Cost of the wider ranges against the base range, in the same run.

``python benchmarks/lookahead_cost.py [--freqs 1,2.5] [--batch 512]
[--ranges lookahead,chatter]``

Times ``jaxsafe.safe_acceleration_range`` and each of ``--ranges``
(``jaxsafe.lookahead_acceleration_range``,
``jaxsafe.chatter_acceleration_range``; all jitted, float64, the wider
ranges' only dtype) on the same reachable iiwa states (from a random
rollout), per frequency: the first call (compile and run), the steady call
time, and the ratio to the base range's. Prints a table and writes
``benchmarks/results/lookahead_cost_<tag>.json`` and ``.md``.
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

RANGES = {"base": js.safe_acceleration_range, "lookahead": js.lookahead_acceleration_range,
          "chatter": js.chatter_acceleration_range}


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
    parser.add_argument("--ranges", default="lookahead",
                        help="comma-separated, timed beside the base range: "
                        + ", ".join(k for k in RANGES if k != "base"))
    parser.add_argument("--tag", default=None, help="results file suffix (default: machine)")
    args = parser.parse_args(argv)
    names = ["base"] + [n for n in args.ranges.split(",") if n != "base"]
    unknown = [n for n in names if n not in RANGES]
    if unknown:
        parser.error(f"--ranges: unknown {unknown}; choose from {sorted(RANGES)}")
    info = machine()
    tag = args.tag or info["platform"]
    rows = []
    for freq in (float(f) for f in args.freqs.split(",")):
        states = reachable_states(freq, args.batch)
        for name in names:
            rows.append(time_range(name, freq, states))
            r = rows[-1]
            print(f"  {freq:g} Hz {name}: first call {r['first_call_s']:.1f} s, "
                  f"{1e3 * r['call_s']:.2f} ms per call", flush=True)
    text = report(args.batch, info, rows, names[1:])
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"lookahead_cost_{tag}.md").write_text(text)
    (RESULTS / f"lookahead_cost_{tag}.json").write_text(json.dumps(
        {"machine": info, "batch": args.batch, "rows": rows}, indent=2))
    print(text)
    return 0


def report(batch: int, info: dict, rows, wider) -> str:
    """The results table, as Markdown: one line per frequency; ``wider``, the
    ranges timed beside the base range."""
    head = "".join(f" {n} ms/call | ratio |" for n in wider)
    first = "".join(f" {n} first call s |" for n in wider)
    lines = [f"# Wider ranges against the base range ({batch} x 7 iiwa states, float64)", "",
             f"Machine: {info}", "",
             f"| freq | base ms/call |{head} base first call s |{first}",
             "|---|---|" + "---|---|" * len(wider) + "---|" + "---|" * len(wider)]
    by = {(r["freq"], r["range"]): r for r in rows}
    for freq in sorted({r["freq"] for r in rows}):
        b = by[(freq, "base")]
        cells = "".join(f" {1e3 * by[(freq, n)]['call_s']:.1f} | "
                        f"{by[(freq, n)]['call_s'] / b['call_s']:.0f} |" for n in wider)
        firsts = "".join(f" {by[(freq, n)]['first_call_s']:.1f} |" for n in wider)
        lines.append(f"| {freq:g} Hz | {1e3 * b['call_s']:.2f} |{cells} "
                     f"{b['first_call_s']:.1f} |{firsts}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
