"""Throughput and compile time of the range against the solver's iteration count and unrolling.

``python benchmarks/solver_variants.py [--variants 12:1,24:1,24:0] [--rounds 5] [--tag cpu]``

A variant ``N:U`` is ``jaxsafe.Solver(iterations=N, unroll=U')``, with ``U'``
from ``U``: 0 a rolled loop, 1 fully unrolled, and k >= 2 a loop whose body
is k iterations (partial unrolling). The process column is each variant's
whole process, the reachable-state rollout (the solve compiled inside a
``lax.scan`` with the default settings, as in training) included; each
variant runs in its own fresh process, so that none reuses another's
compilation caches. In each, the jitted range on
4096 x 7 reachable 4 Hz iiwa states (``throughput.reachable_states``) is
compiled in float32 and float64 and then timed ``--rounds`` times (each at
least ``throughput.MIN_SECONDS``); the best round is reported, since this
machine's speed varies between runs by several times. The variants are timed
one after another, so compare ratios within one run. Prints a table and
writes ``benchmarks/results/solver_variants_<tag>.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
RESULTS = HERE / "results"
BATCH, FREQ = 4096, 4.0


def measure(iterations: int, unroll: bool | int, rounds: int) -> dict:
    """One variant, in this process: compile seconds and best joint evals/s per dtype."""
    sys.path.insert(0, str(HERE))
    import throughput as tp  # noqa: I001  (first: sets the CPU flag and float64 before jax runs)

    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxsafe as js

    solver = js.Solver(iterations=iterations, unroll=unroll)
    states = tp.reachable_states(FREQ, BATCH)
    out = {"iterations": iterations, "unroll": unroll, "machine": tp.machine()}
    for dtype in (np.float32, np.float64):
        limits = js.JointLimits.iiwa7(1.0 / FREQ).astype(dtype)
        p, v, a = (jnp.asarray(x, dtype) for x in states)
        fn = jax.jit(lambda p, v, a, lim=limits, d=dtype: js.safe_acceleration_range(
            lim, d(1.0 / FREQ), p, v, a, solver=solver))
        start = time.perf_counter()
        jax.block_until_ready(fn(p, v, a))
        name = np.dtype(dtype).name
        out[f"compile_s_{name}"] = time.perf_counter() - start
        out[f"rate_{name}"] = max(tp.calls_per_second(fn, p, v, a) * BATCH * 7
                                  for _ in range(rounds))
    return out


def _unroll(u: int):
    """``U`` of a variant: 0 a rolled loop, 1 fully unrolled, k >= 2 a loop
    whose body is k iterations (``lax.fori_loop(unroll=k)``)."""
    return {0: False, 1: True}.get(u, u)


def _unroll_name(unroll) -> str:
    if unroll is True or unroll is False:
        return "yes" if unroll else "no"
    return f"{unroll} per trip"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", default="12:1,24:1,24:0")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--tag", default="cpu")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # N:U, run in this process
    args = parser.parse_args(argv)
    if args.one:
        n, u = args.one.split(":")
        print(json.dumps(measure(int(n), _unroll(int(u)), args.rounds)))
        return 0
    rows = []
    for variant in args.variants.split(","):
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, __file__, "--one", variant,
                               "--rounds", str(args.rounds)],
                              capture_output=True, text=True, check=True)
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        r["process_s"] = time.perf_counter() - start
        print(f"{variant}: float32 {r['rate_float32']:.3e}/s, float64 {r['rate_float64']:.3e}/s",
              flush=True)
    base = rows[0]
    lines = [f"# Range throughput against solver variant ({BATCH} x 7, {FREQ:g} Hz iiwa states)",
             "", f"Machine: {base['machine']}", "",
             f"Best of {args.rounds} rounds per variant, each variant in a fresh process; "
             f"ratios against the first row.", "",
             "| iterations | unrolled | float32 joint evals/s | ratio | float64 joint evals/s "
             "| ratio | compile s (f32 / f64) | process s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['iterations']} | {_unroll_name(r['unroll'])} "
            f"| {r['rate_float32']:.3e} | {r['rate_float32'] / base['rate_float32']:.2f} "
            f"| {r['rate_float64']:.3e} | {r['rate_float64'] / base['rate_float64']:.2f} "
            f"| {r['compile_s_float32']:.1f} / {r['compile_s_float64']:.1f} "
            f"| {r['process_s']:.0f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"solver_variants_{args.tag}.md").write_text(text)
    (RESULTS / f"solver_variants_{args.tag}.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
