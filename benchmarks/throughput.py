"""Joint evaluations per second of ``safe_acceleration_range`` against batch size.

``python benchmarks/throughput.py [--batches 1,64,512,4096,32768] [--freq 4]``

Times the jitted batched range on states taken from a random rollout of the
iiwa (so they are reachable), in float32 and float64, and, in the same run,
the reference library klimits (one 7-joint Python call per state, if it is
installed) as a ratio of per-joint throughput. Prints a table and writes
``benchmarks/results/throughput_<machine>.json`` and ``.md``.

Every configuration is compiled first; then ``--rounds`` rounds each time
klimits and every configuration once, in turn. A row's rate is the median
over rounds, and its ratio the median of the rounds' ratios (each against
klimits timed in the same round), with their least and greatest: this
2-core machine's speed drifts by up to 2x over minutes (klimits alone
timed at 3.2e5 and 1.65e5 joint evaluations/s minutes apart, session 38),
which one klimits timing at the start would put into every ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import time

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxsafe as js  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
MIN_SECONDS = 0.5  # time each configuration for at least this long
CPU_PEER_BATCH = 65536  # largest batch timed on the host CPU beside an accelerator
# klimits calls per round: 0.3 to 0.7 s at its 1.6e5 to 3.2e5 joint
# evaluations/s here, about MIN_SECONDS, so that each round's ratio compares
# timings over a like span of the machine's drift.
KLIMITS_CALLS = 15000


def machine() -> dict:
    dev = jax.devices()[0]
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    return {"platform": dev.platform, "device": getattr(dev, "device_kind", str(dev)),
            "cpu": cpu, "cores": os.cpu_count(), "jax": jax.__version__,
            "host": platform.node()}


def reachable_states(freq: float, n: int, seed: int = 0):
    """``n`` states (pos, vel, acc) of shape (n, 7) from random iiwa rollouts.

    Rolled out on the CPU even on an accelerator host: it spares the
    accelerator a compile (about a minute on an H100) for a few hundred steps.
    """
    with jax.default_device(jax.devices("cpu")[0]):
        return _reachable_states(freq, n, seed)


def _reachable_states(freq: float, n: int, seed: int):
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    batch = 256
    steps = max(n // batch + 1, 8)
    z = jnp.zeros((batch, 7))
    acts = jax.random.uniform(jax.random.PRNGKey(seed), (steps, batch, 7), minval=-1, maxval=1)
    tr = jax.jit(lambda a: js.rollout(limits, dt, z, z, z, a))(acts)
    flat = lambda x: np.asarray(x[1:]).reshape(-1, 7)[:n]
    return flat(tr.pos), flat(tr.vel), flat(tr.acc)


def compiled_jax(freq: float, states, batch: int, dtype, device=None):
    """The jitted range on ``batch`` states in ``dtype`` on ``device``,
    compiled and run once, as a call of no arguments."""
    dt = 1.0 / freq
    device = device or jax.devices()[0]
    with jax.default_device(device):
        limits = js.JointLimits.iiwa7(dt).astype(dtype)
        reps = -(-batch // len(states[0]))
        p, v, a = (jax.device_put(jnp.asarray(np.tile(x, (reps, 1))[:batch], dtype), device)
                   for x in states)
        fn = jax.jit(lambda p, v, a: js.safe_acceleration_range(limits, dtype(dt), p, v, a))
        start = time.perf_counter()
        # Compiled ahead: a jitted call outside this default-device context
        # would miss its cache and compile again.
        fn = fn.lower(p, v, a).compile()
        jax.block_until_ready(fn(p, v, a))
    print(f"  {batch} x 7 {np.dtype(dtype).name}: compiled and ran once in "
          f"{time.perf_counter() - start:.1f} s", flush=True)
    return lambda: fn(p, v, a)


def calls_per_second(fn, *args) -> float:
    """Calls per second of ``fn(*args)`` (compiled already): at least 3 calls
    and MIN_SECONDS, each waited for."""
    calls, start = 0, time.perf_counter()
    while True:
        jax.block_until_ready(fn(*args))
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= MIN_SECONDS and calls >= 3:
            return calls / elapsed


def klimits_timer(freq: float, states, n_calls: int = KLIMITS_CALLS):
    """``() -> joint evaluations per second`` of klimits (``n_calls`` 7-joint
    calls from Python, cycling through the states), or None where it is not
    installed (e.g. on an accelerator host)."""
    try:
        from peers import klimits_range
        f = klimits_range(freq)
    except ImportError:
        return None
    p, v, a = states

    def rate() -> float:
        start = time.perf_counter()
        for i in range(n_calls):
            k = i % len(p)
            f(p[k], v[k], a[k])
        return n_calls * 7 / (time.perf_counter() - start)

    return rate


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", default="1,64,512,4096,32768",
                        help="comma-separated numbers of 7-joint states per call")
    parser.add_argument("--freq", type=float, default=4.0)
    parser.add_argument("--dtypes", default="float32,float64")
    parser.add_argument("--tag", default=None, help="results file suffix (default: machine)")
    parser.add_argument("--rounds", type=int, default=5,
                        help="interleaved timing rounds (klimits, then every configuration)")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds must be at least 1, got {args.rounds}")
    batches = [int(b) for b in args.batches.split(",")]
    dtypes = [np.dtype(d).type for d in args.dtypes.split(",")]
    info = machine()
    states = reachable_states(args.freq, min(max(batches), 65536))
    klimits = klimits_timer(args.freq, states)
    configs = [(batch, dtype, info["platform"], None) for batch in batches for dtype in dtypes]
    if info["platform"] != "cpu":
        # Same-run peer on an accelerator host: the same jitted function on the
        # host's CPUs (klimits is usually not installed there).
        configs += [(min(max(batches), CPU_PEER_BATCH), dtype, "cpu (same host)",
                     jax.devices("cpu")[0]) for dtype in dtypes]
    calls = [compiled_jax(args.freq, states, batch, dtype, device)
             for batch, dtype, _, device in configs]
    tag = args.tag or f"{info['platform']}_{info['device']}".replace(" ", "_").replace("/", "_")
    refs, rates = [], [[] for _ in configs]
    for r in range(args.rounds):
        if klimits is not None:
            refs.append(klimits())
        for (batch, dtype, where, _), call, got in zip(configs, calls, rates):
            got.append(calls_per_second(call) * batch * 7)
            print(f"  round {r + 1}: {where} {batch} x 7 {np.dtype(dtype).name}: "
                  f"{got[-1]:.3e} joint evals/s", flush=True)
        rows = [row(config, got, refs) for config, got in zip(configs, rates)]
        text = write(tag, args.freq, info, refs, rows)  # every round: a run cut off keeps it
    print(text)
    return 0


def row(config, rates: list, refs: list) -> dict:
    """A results row: the median rate over the rounds and, where klimits was
    timed, the median, least and greatest of the rounds' ratios."""
    batch, dtype, where, _ = config
    ratios = [got / ref for got, ref in zip(rates, refs)]
    return {"batch": batch, "joints": batch * 7, "dtype": np.dtype(dtype).name,
            "platform": where, "rounds": len(rates),
            "joint_evals_per_s": float(np.median(rates)),
            "joint_evals_per_s_rounds": rates,
            "ratio_vs_klimits": float(np.median(ratios)) if ratios else None,
            "ratio_vs_klimits_min": min(ratios) if ratios else None,
            "ratio_vs_klimits_max": max(ratios) if ratios else None}


def write(tag: str, freq: float, info: dict, refs: list, rows: list) -> str:
    """Writes the results files; returns the table."""
    text = report(freq, info, refs, rows)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"throughput_{tag}.md").write_text(text)
    (RESULTS / f"throughput_{tag}.json").write_text(json.dumps(
        {"machine": info, "freq": freq,
         "klimits_joint_evals_per_s": float(np.median(refs)) if refs else None,
         "klimits_joint_evals_per_s_rounds": refs, "rows": rows}, indent=2))
    return text


def report(freq: float, info: dict, refs: list, rows) -> str:
    """The results table, as Markdown."""
    ref = (f"median {np.median(refs):.3e} joint evals/s over {len(refs)} rounds "
           f"(least {min(refs):.3e}, greatest {max(refs):.3e})" if refs else "not installed")
    lines = [f"# Throughput of safe_acceleration_range ({freq:g} Hz iiwa states)", "",
             f"Machine: {info}", "",
             f"klimits (7-joint Python calls, timed in each round): {ref}", "",
             "Rates: medians over the rounds; x klimits: the median of the rounds' ratios "
             "(least to greatest).", "",
             "| platform | batch x 7 | dtype | joint evals/s | x klimits |",
             "|---|---|---|---|---|"]
    for r in rows:
        ratio = ("-" if r["ratio_vs_klimits"] is None else
                 f"{r['ratio_vs_klimits']:.1f} ({r['ratio_vs_klimits_min']:.1f} to "
                 f"{r['ratio_vs_klimits_max']:.1f})")
        lines.append(f"| {r['platform']} | {r['batch']} x 7 | {r['dtype']} "
                     f"| {r['joint_evals_per_s']:.3e} | {ratio} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
