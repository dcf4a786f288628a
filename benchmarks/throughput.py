"""Joint evaluations per second of ``safe_acceleration_range`` against batch size.

``python benchmarks/throughput.py [--batches 1,64,512,4096,32768] [--freq 4]``

Times the jitted batched range on states taken from a random rollout of the
iiwa (so they are reachable), in float32 and float64, and, in the same run,
the reference library klimits (one 7-joint Python call per state, if it is
installed) as a ratio of per-joint throughput. Prints a table and writes
``benchmarks/results/throughput_<machine>.json`` and ``.md``.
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


def time_jax(freq: float, states, batch: int, dtype, device=None) -> float:
    """Joint evaluations per second for one batch size and dtype on ``device``."""
    with jax.default_device(device or jax.devices()[0]):
        return _time_jax(freq, states, batch, dtype)


def _time_jax(freq: float, states, batch: int, dtype) -> float:
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt).astype(dtype)
    reps = -(-batch // len(states[0]))
    p, v, a = (jnp.asarray(np.tile(x, (reps, 1))[:batch], dtype) for x in states)
    fn = jax.jit(lambda p, v, a: js.safe_acceleration_range(limits, dtype(dt), p, v, a))
    start = time.perf_counter()
    jax.block_until_ready(fn(p, v, a))  # compile
    print(f"  {batch} x 7 {np.dtype(dtype).name}: compiled and ran once in "
          f"{time.perf_counter() - start:.1f} s", flush=True)
    return calls_per_second(fn, p, v, a) * batch * 7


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


def time_klimits(freq: float, states, n_calls: int = 20000) -> float | None:
    """Joint evaluations per second of klimits (7-joint calls from Python)."""
    try:
        from peers import klimits_range
        f = klimits_range(freq)
    except ImportError:  # klimits not installed (e.g. on an accelerator host)
        return None
    p, v, a = states
    n = min(n_calls, len(p))
    start = time.perf_counter()
    for i in range(n):
        f(p[i], v[i], a[i])
    return n * 7 / (time.perf_counter() - start)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", default="1,64,512,4096,32768",
                        help="comma-separated numbers of 7-joint states per call")
    parser.add_argument("--freq", type=float, default=4.0)
    parser.add_argument("--dtypes", default="float32,float64")
    parser.add_argument("--tag", default=None, help="results file suffix (default: machine)")
    args = parser.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    dtypes = [np.dtype(d).type for d in args.dtypes.split(",")]
    info = machine()
    states = reachable_states(args.freq, min(max(batches), 65536))
    ref = time_klimits(args.freq, states)
    rows = []

    def measure(batch, dtype, platform, device=None):
        rate = time_jax(args.freq, states, batch, dtype, device)
        rows.append({"batch": batch, "joints": batch * 7, "dtype": np.dtype(dtype).name,
                     "platform": platform, "joint_evals_per_s": rate,
                     "ratio_vs_klimits": None if ref is None else rate / ref})
        print(f"  {platform} {batch} x 7 {np.dtype(dtype).name}: {rate:.3e} joint evals/s",
              flush=True)
        write(rows)  # after every row: a run cut off still leaves what it measured

    tag = args.tag or f"{info['platform']}_{info['device']}".replace(" ", "_").replace("/", "_")

    def write(rows):
        text = report(args.freq, info, ref, rows)
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / f"throughput_{tag}.md").write_text(text)
        (RESULTS / f"throughput_{tag}.json").write_text(json.dumps(
            {"machine": info, "freq": args.freq, "klimits_joint_evals_per_s": ref,
             "rows": rows}, indent=2))
        return text

    for batch in batches:
        for dtype in dtypes:
            measure(batch, dtype, info["platform"])
    if info["platform"] != "cpu":
        # Same-run peer on an accelerator host: the same jitted function on the
        # host's CPUs (klimits is usually not installed there).
        for dtype in dtypes:
            measure(min(max(batches), CPU_PEER_BATCH), dtype, "cpu (same host)",
                    jax.devices("cpu")[0])
    print(write(rows))
    return 0


def report(freq: float, info: dict, ref, rows) -> str:
    """The results table, as Markdown."""
    lines = [f"# Throughput of safe_acceleration_range ({freq:g} Hz iiwa states)", "",
             f"Machine: {info}", "",
             f"klimits (7-joint Python calls, same run): "
             f"{'not installed' if ref is None else f'{ref:.3e} joint evals/s'}", "",
             "| platform | batch x 7 | dtype | joint evals/s | x klimits |",
             "|---|---|---|---|---|"]
    for r in rows:
        ratio = "-" if r["ratio_vs_klimits"] is None else f"{r['ratio_vs_klimits']:.1f}"
        lines.append(f"| {r['platform']} | {r['batch']} x 7 | {r['dtype']} "
                     f"| {r['joint_evals_per_s']:.3e} | {ratio} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
