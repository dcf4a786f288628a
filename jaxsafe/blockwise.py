"""Run an elementwise function over 1-D arrays as one Pallas kernel.

XLA fuses an elementwise program into kernels by heuristics. For the safe
range solve (a few thousand elementwise operations per joint, with heavy
reuse of intermediates) XLA:GPU's fusion ran 22x slower than this kernel on
an H200 (``benchmarks/kernels.py``, ``benchmarks/results/kernels_gpu.md``):
a similar number of kernels (17 against 20), but an optimized program 5.5x
larger, which points at intermediates recomputed in each fusion that uses
them. Here the whole function runs inside one kernel per block of elements:
intermediates live in registers (or the thread's spill stack), never in
arrays in global memory, and memory sees only the operands and the results.
On GPU the kernel is compiled by Triton; elsewhere, and in the tests, it runs
in Pallas' interpreter (the same jaxpr, evaluated by XLA).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

__all__ = ["blockwise"]

# Defaults for elements per kernel program, and warps per program on GPU
# (Triton), read at each call (benchmarks/kernels.py varies them, variants
# pallas_b*). 128 over 4 warps is one element per thread: a long program
# needs many registers per element, and one per thread keeps it from
# spilling. The compacted range on 4194304 x 7 float32 iiwa states (NVIDIA
# H200, session 35, results/kernels_gpu_s35_blocks.md), joint evaluations
# per second at 4 / 20 Hz: 128 over 4 warps 1.61e9 / 2.84e9, 64 over 2
# 1.64e9 / 2.90e9 (also one per thread), 256 over 4 (the default before)
# 1.41e9 / 2.63e9, 128 over 8 and 64 over 4 (half the threads idle)
# 0.98e9 / 1.76e9 and 1.04e9 / 1.90e9. 128 over 4 rather than 64 over 2: the
# two are within 2% in one run, and 4 warps per program is what the kernel
# ran with before.
BLOCK = 128
NUM_WARPS = 4


def _compiler_params(num_warps: int):
    from jax.experimental.pallas import triton as pltriton

    return pltriton.CompilerParams(num_warps=num_warps, num_stages=1)


def blockwise(fn: Callable[..., Sequence[jnp.ndarray]], operands: Sequence[jnp.ndarray],
              out_dtypes: Sequence, *, block: int | None = None,
              num_warps: int | None = None, interpret: bool = False) -> list[jnp.ndarray]:
    """``fn(*operands)`` computed block by block in one kernel.

    Args:
      fn: elementwise in its operands (each output element depends only on the
        operands' elements at the same index) and built from ``jax.numpy``
        operations that Pallas lowers; returns one array per ``out_dtypes``.
      operands: 1-D arrays of one length ``n`` (>= 1).
      out_dtypes: dtype of each output.
      block, num_warps: elements per kernel program (a power of 2), and warps
        per program on GPU; ``None``: :data:`BLOCK`, :data:`NUM_WARPS`.
      interpret: run in Pallas' interpreter (any backend).

    Not differentiable (JAX cannot differentiate through the batching rule):
    a caller that needs derivatives defines them with ``jax.custom_jvp``, as
    :mod:`jaxsafe.search` does.

    Returns:
      The outputs of ``fn``, each of shape ``(n,)``. The last block is padded
      with copies of the last element (so that the padding is a valid input
      too) and the padding is dropped.
    """
    block = BLOCK if block is None else block
    num_warps = NUM_WARPS if num_warps is None else num_warps

    # Under vmap the batch axis folds into the element axis (fn is
    # elementwise), instead of Pallas' own rule: one more grid axis, which
    # for a 7-joint robot per batch element would fill 7 of each block's lanes.
    @jax.custom_batching.custom_vmap
    def call(*ops):
        return _launch(fn, ops, out_dtypes, block, num_warps, interpret)

    @call.def_vmap
    def _fold_batch(axis_size, in_batched, *ops):
        ops = [o if b else jnp.broadcast_to(o, (axis_size, *o.shape))
               for o, b in zip(ops, in_batched)]
        outs = call(*(o.reshape(-1) for o in ops))
        return [o.reshape(axis_size, -1) for o in outs], [True] * len(outs)

    return call(*operands)


def _launch(fn, operands, out_dtypes, block, num_warps, interpret):
    n = operands[0].shape[0]
    if any(o.shape != (n,) for o in operands):
        raise ValueError(f"blockwise operands must all have shape ({n},), got "
                         f"{[o.shape for o in operands]}")
    padded = pl.cdiv(n, block) * block
    ops = [jnp.pad(o, (0, padded - n), mode="edge") for o in operands]

    def kernel(*refs):
        ins, outs = refs[:len(ops)], refs[len(ops):]
        results = fn(*(ref[...] for ref in ins))
        for ref, value in zip(outs, results):
            ref[...] = value.astype(ref.dtype)

    spec = pl.BlockSpec((block,), lambda i: (i,))
    out = pl.pallas_call(
        kernel,
        out_shape=[jax.ShapeDtypeStruct((padded,), d) for d in out_dtypes],
        grid=(padded // block,),
        in_specs=[spec] * len(ops),
        out_specs=[spec] * len(out_dtypes),
        compiler_params=None if interpret else _compiler_params(num_warps),
        interpret=interpret,
        name="jaxsafe_blockwise",
    )(*ops)
    return [o[:n] for o in out]
