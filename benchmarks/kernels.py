"""How ``safe_acceleration_range`` compiles on this backend, per solver variant.

``python benchmarks/kernels.py [--batch 1048576] [--dtype float32] [--tag T]``

For solver variants (see ``_variant``: fused by XLA, its loop not unrolled,
one Pallas kernel per block of joints at several block sizes), prints and
writes ``benchmarks/results/kernels_<tag>.json`` and ``.md``: compile time,
the number of kernels in the optimized program (XLA fusions, loop bodies
included, and Triton calls), the size of the optimized HLO text, and joint
evaluations per second. On an accelerator it tells a fused solve (a handful
of kernels) from one that XLA split into many, each streaming its
intermediates through memory; the CPU run beside it is the peer (there the
Pallas variants run in Pallas' interpreter).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import re
import time

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from throughput import calls_per_second, machine, reachable_states  # noqa: E402

import jaxsafe as js  # noqa: E402
from jaxsafe import blockwise, ranges, search  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
FREQ = 4.0  # Hz, the default, as benchmarks/throughput.py


@contextlib.contextmanager
def _variant(name: str):
    """The solver settings of a variant (a :class:`jaxsafe.Solver`), yielded.

    ``default`` (the defaults), ``xla`` (fused by XLA), ``loop`` (xla, the
    bracketing loop not unrolled), ``flat`` (xla, every operand broadcast to
    the state's shape and flattened, ``ranges.JOINT_MAJOR`` off and restored:
    the layout before session 38), ``unflat`` (xla, operands at their broadcast
    shape: ``ranges._flat_operands`` replaced, ``JOINT_MAJOR`` off, both
    restored), ``pallas``
    (Pallas kernels, compacted where large: a first pass, then the whole
    solve on a buffer of the undecided elements), ``pallas_plain`` (one
    Pallas kernel over all elements, ``Solver(compact=False)``), either
    followed by ``_b<B>_w<W>`` (blocks of B elements, W warps:
    ``blockwise.BLOCK`` and ``NUM_WARPS``, restored) and by ``_f<K1>.<K2>...``
    (buffers of 1/K1, 1/K2, ... of the elements:
    ``search.COMPACT_FRACTIONS_KERNEL``,
    restored).
    """
    # _flat_operands, JOINT_MAJOR and the block and buffer settings are read when a
    # function is traced, and jit caches its traces
    # (ranges._range_with_status is jitted), so a variant that changes them
    # clears the caches around it.
    saved = (ranges._flat_operands, ranges.JOINT_MAJOR, blockwise.BLOCK, blockwise.NUM_WARPS,
             search.COMPACT_FRACTIONS_KERNEL)
    solver = js.Solver()
    try:
        if name in ("xla", "loop", "flat", "unflat"):
            solver = solver._replace(kernel="xla")
        if name in ("flat", "unflat"):
            jax.clear_caches()
            ranges.JOINT_MAJOR = False
        if name == "loop":
            solver = solver._replace(unroll=False)
        elif name == "unflat":
            ranges._flat_operands = lambda shape, *ops: jax.lax.optimization_barrier(
                jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, shape), ops))
        elif name.startswith("pallas"):
            solver = solver._replace(
                kernel="pallas" if jax.default_backend() == "gpu" else "interpret")
            match = re.fullmatch(
                r"pallas(_plain)?(?:_b(\d+)_w(\d+))?(?:_f([1-9]\d*(?:\.[1-9]\d*)*))?", name)
            if match is None:
                raise ValueError(f"unknown variant {name!r}")
            plain, block, warps, fractions = match.groups()
            if plain and fractions:
                raise ValueError(f"variant {name!r}: the plain kernel has no buffers")
            if plain:
                solver = solver._replace(compact=False)
            if block or fractions:
                jax.clear_caches()
            if block:
                blockwise.BLOCK, blockwise.NUM_WARPS = int(block), int(warps)
            if fractions:
                search.COMPACT_FRACTIONS_KERNEL = tuple(1 / int(k) for k in fractions.split("."))
        elif name not in ("default", "xla", "flat"):
            raise ValueError(f"unknown variant {name!r}")
        yield solver
    finally:
        if (ranges._flat_operands, ranges.JOINT_MAJOR, blockwise.BLOCK, blockwise.NUM_WARPS,
                search.COMPACT_FRACTIONS_KERNEL) != saved:
            (ranges._flat_operands, ranges.JOINT_MAJOR, blockwise.BLOCK, blockwise.NUM_WARPS,
             search.COMPACT_FRACTIONS_KERNEL) = saved
            jax.clear_caches()


def _kernel_count(hlo_text: str) -> int:
    """Fusions (``kind=k...``, loop bodies included) and Triton custom calls."""
    return (len(re.findall(r"kind=k\w+", hlo_text))
            + len(re.findall(r'custom_call_target="[^"]*triton', hlo_text)))


def measure(name: str, states, batch: int, dtype, freq: float = FREQ) -> dict:
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt).astype(dtype)
    reps = -(-batch // len(states[0]))
    p, v, a = (jnp.asarray(np.tile(x, (reps, 1))[:batch], dtype) for x in states)
    with _variant(name) as solver:
        fn = jax.jit(lambda p, v, a: js.safe_acceleration_range(limits, dtype(dt), p, v, a,
                                                                solver=solver))
        start = time.perf_counter()
        compiled = fn.lower(p, v, a).compile()
        compile_s = time.perf_counter() - start
    text = compiled.as_text()
    jax.block_until_ready(compiled(p, v, a))
    rate = calls_per_second(compiled, p, v, a) * batch * 7
    row = {"variant": name, "freq": freq, "batch": batch, "dtype": np.dtype(dtype).name,
           "compile_s": compile_s, "fused_kernels": _kernel_count(text),
           "hlo_chars": len(text), "joint_evals_per_s": rate}
    print(row, flush=True)
    return row


def write(tag: str, info: dict, rows: list) -> str:
    """The results table, as Markdown, written with the rows as JSON."""
    lines = ["# How safe_acceleration_range compiles (iiwa states)", "",
             f"Machine: {info}", "",
             "| variant | Hz | batch x 7 | dtype | compile s | fused kernels | HLO chars "
             "| joint evals/s |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['variant']} | {r['freq']:g} | {r['batch']} x 7 | {r['dtype']} "
              f"| {r['compile_s']:.1f} "
              f"| {r['fused_kernels']} | {r['hlo_chars']} | {r['joint_evals_per_s']:.3e} |"
              for r in rows]
    text = "\n".join(lines) + "\n"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"kernels_{tag}.md").write_text(text)
    (RESULTS / f"kernels_{tag}.json").write_text(json.dumps({"machine": info, "rows": rows},
                                                            indent=2))
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument("--variants", default="xla,loop,pallas")
    parser.add_argument("--freqs", default=str(FREQ), help="comma-separated, Hz")
    parser.add_argument("--tag", default=None)
    args = parser.parse_args(argv)
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    info = machine()
    dtype = np.dtype(args.dtype).type
    tag = args.tag or info["platform"]
    rows = []
    for freq in (float(f) for f in args.freqs.split(",")):
        states = reachable_states(freq, min(args.batch, 65536))
        for variant in args.variants.split(","):
            rows.append(measure(variant, states, args.batch, dtype, freq))
            text = write(tag, info, rows)  # after every row: a run cut off keeps what it measured
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
