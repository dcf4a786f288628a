"""The solve as Pallas kernels (jaxsafe.blockwise): the plain kernel gives the
same ranges, status and gradients as XLA's fusion of the solve, batching folds
into the element axis, large calls compact (a first-pass kernel and a
buffer's), and the kernels lower to Triton for CUDA GPUs (checked here
without a GPU)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import actions, iiwa_rollout_states, random_limits, undecided_shares

import jaxsafe as js
from jaxsafe import blockwise, search


def _solver(kernel: str) -> js.Solver:
    """The solver settings with ``kernel``, the loop as the comparisons run it
    (ROLLED), no closed-form end, which the plain kernel leaves out by
    default (``Solver.closed_form``), and no compaction (the rolled loop
    solves both sides in one solve, over 8192 elements for _states), so both
    sides run the same plain program; the compacted kernels are tested
    below."""
    return js.Solver(kernel=kernel, unroll=ROLLED, closed_form=False, compact=False)


def _states(dtype, freq=4.0, steps=30, robots=24):
    dt = 1.0 / freq
    limits = random_limits(seed=7, n=7, dt=dt)
    z = jnp.zeros((robots, 7))
    tr = jax.jit(lambda a: js.rollout(limits, dt, z, z, z, a))(
        actions("random", 5, steps, (robots, 7)))
    flat = lambda x: jnp.asarray(x[:-1].reshape(-1, 7), dtype)
    return limits.astype(dtype), dtype(dt), flat(tr.pos), flat(tr.vel), flat(tr.acc)


# The XLA side of each comparison runs the solver's loop rolled (unroll=False):
# the kernels' body is that rolled loop (search._solve_blockwise and
# search._passes ignore ``unroll``), and the rolled program compiles in a fraction of the unrolled
# one's time (rolled and unrolled XLA programs may round apart:
# search.py, Solver.unroll).
ROLLED = False


def _range(limits, dt, p, v, a, kernel: str):
    return jax.jit(lambda p, v, a: js.safe_acceleration_range_with_status(
        limits, dt, p, v, a, solver=_solver(kernel)))(p, v, a)


# float64 is slow-marked (33 s of CI): the vmap test below compares the float64
# kernel's ranges with XLA's on the same states at 1e-12, and the gradient test
# runs it in float64 too; only this one's status comparison is left out.
@pytest.mark.parametrize("dtype", [np.float32, pytest.param(np.float64, marks=pytest.mark.slow)])
def test_kernel_gives_the_same_ranges_and_status(dtype):
    limits, dt, p, v, a = _states(dtype)
    ref = _range(limits, dt, p, v, a, "xla")
    got = _range(limits, dt, p, v, a, "interpret")
    # Same operations on the same values; allow a few ulps of the acceleration
    # scale for a different contraction of multiply-adds, nothing more.
    scale = float(np.max(np.abs(np.asarray(limits.acc_max))))
    atol = 8 * float(np.finfo(dtype).eps) * scale
    for r, g in zip(ref[:2], got[:2]):
        np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=0, atol=atol)
    np.testing.assert_array_equal(np.asarray(got[2]), np.asarray(ref[2]))
    assert np.all(np.asarray(got[0]) <= np.asarray(got[1]))


def _pallas_calls(jaxpr):
    """Every pallas_call equation in a (closed) jaxpr, sub-jaxprs in params included."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "pallas_call":
            found.append(eqn)
            continue
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                if hasattr(sub, "eqns") or hasattr(getattr(sub, "jaxpr", None), "eqns"):
                    found += _pallas_calls(sub)
    return found


def test_vmap_folds_the_batch_into_one_flat_kernel():
    limits, dt, p, v, a = _states(np.float64)
    f = jax.vmap(lambda p, v, a: js.safe_acceleration_range(
        limits, dt, p, v, a, solver=js.Solver(kernel="interpret", closed_form=False)))
    calls = _pallas_calls(jax.make_jaxpr(f)(p, v, a))
    # One kernel per side, each over all batch x 7 elements as one flat axis
    # (Pallas' own batching rule would give (batch, block) operands instead).
    padded = -(-p.size // blockwise.BLOCK) * blockwise.BLOCK
    assert len(calls) == 2
    for eqn in calls:
        assert {var.aval.shape for var in eqn.invars} == {(padded,)}
    lo, hi = jax.jit(f)(p, v, a)
    ref_lo, ref_hi = _range(limits, dt, p, v, a, "xla")[:2]
    np.testing.assert_allclose(np.asarray(lo), np.asarray(ref_lo), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(hi), np.asarray(ref_hi), rtol=0, atol=1e-12)


# Slow (CI's time, session 47: about 40 s, interpreting the kernels): CI has
# no accelerator, and the other tests here run the kernels on small calls
# only, so in CI the compacted kernels' values go unchecked (run -m slow).
@pytest.mark.slow
def test_large_calls_run_the_kernels_compacted(monkeypatch):
    """From COMPACT_MIN_ELEMENTS elements per side the kernels compact
    (search._passes): a first-pass kernel, then the whole solve's kernel on
    the smallest buffer that holds the undecided elements (a kernel per
    buffer size, and one over all elements where none does). Same ends and
    status as XLA's plain program (the loop rolled, as in the kernels; the
    closed form taken, as by default). One buffer of 1/8 here (the defaults compile four,
    which doubles the interpreter's compile time): reachable 4 Hz iiwa states
    leave 8 to 10% of the sides undecided, so the buffer, not the kernel
    over all elements, runs."""
    monkeypatch.setattr(search, "COMPACT_FRACTIONS_KERNEL", (1 / 8,))
    dt = 0.25
    lim = js.JointLimits.iiwa7(dt)
    batch = 40
    steps = -(-search.COMPACT_MIN_ELEMENTS // (7 * batch)) + 1
    p, v, a = iiwa_rollout_states(dt, batch, steps, seed=2)
    assert p.size >= search.COMPACT_MIN_ELEMENTS
    kernels = js.Solver(kernel="interpret")
    f = jax.jit(lambda p, v, a: js.safe_acceleration_range_with_status(
        lim, dt, p, v, a, solver=kernels))
    # per side: the first pass, the buffer's kernel and the kernel over all
    assert len(_pallas_calls(jax.make_jaxpr(f)(p, v, a))) == 2 * 3
    # the premise: each side's undecided elements fit the buffer
    for undecided in undecided_shares(lim, dt, p, v, a):
        assert 0.01 < undecided <= 1 / 8, undecided
    lo, hi, status = (np.asarray(x) for x in f(p, v, a))
    plain = js.Solver(kernel="xla", unroll=ROLLED, compact=False)  # the kernels' loop
    rlo, rhi, rstatus = (np.asarray(x) for x in jax.jit(
        lambda p, v, a: js.safe_acceleration_range_with_status(lim, dt, p, v, a,
                                                               solver=plain))(p, v, a))
    np.testing.assert_array_equal(status, rstatus)
    # A closed-form end and a root of the same residual differ by the
    # search's convergence (seen: 1e-12); the bound of tests/test_compact.py.
    np.testing.assert_allclose(lo, rlo, rtol=0, atol=1e-9)
    np.testing.assert_allclose(hi, rhi, rtol=0, atol=1e-9)


@pytest.mark.slow  # 46-66 s of tracing on the 2-core CPU
def test_second_order_derivatives_trace_with_the_kernel():
    """At second order the kernel's own derivative rule (XLA's program) is used:
    without it, differentiating the batching rule recursed without end, on the
    CPU too ("pallas" is the branch "auto" takes on a CUDA GPU). Traced only:
    compiling a Hessian of the unrolled solve takes minutes."""
    limits = js.JointLimits.iiwa7(0.1)
    v, a = jnp.full((1, 7), 0.2), jnp.zeros((1, 7))
    f = lambda p: js.safe_acceleration_range(limits, 0.1, p, v, a,
                                             solver=js.Solver(kernel="pallas"))[1].sum()
    traced = jax.jit(jax.jacfwd(jax.grad(f))).trace(jnp.full((1, 7), 0.1))
    assert traced.out_info.shape == (1, 7, 1, 7)


def test_gradients_with_the_kernel_match():
    # 40 states spread over the module's rollout (its compile is shared).
    limits, dt, p, v, a = _states(np.float64)
    p, v, a = p[::18], v[::18], a[::18]

    def grads(kernel):
        return jax.jit(jax.grad(lambda p, v, a: sum(
            e.sum() for e in js.safe_acceleration_range(limits, dt, p, v, a,
                                                        solver=_solver(kernel))),
            argnums=(0, 1, 2)))(p, v, a)

    ref = grads("xla")
    got = grads("interpret")
    for r, g in zip(ref, got):
        assert np.isfinite(np.asarray(g)).all()
        np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("n", [1, 7, 257])
def test_blockwise_pads_and_drops_the_last_block(n):
    x = jnp.arange(n, dtype=jnp.float32)
    y, k = blockwise.blockwise(lambda x: (2.0 * x, (x > 3).astype(jnp.int32)), (x,),
                               (jnp.float32, jnp.int32), block=128, interpret=True)
    np.testing.assert_array_equal(np.asarray(y), 2.0 * np.arange(n))
    np.testing.assert_array_equal(np.asarray(k), (np.arange(n) > 3).astype(np.int32))


def test_blockwise_rejects_operands_of_different_lengths():
    with pytest.raises(ValueError, match="shape"):
        blockwise.blockwise(lambda x, y: (x + y,), (jnp.zeros(4), jnp.zeros(5)),
                            (jnp.float32,), interpret=True)


@pytest.mark.parametrize("dtype,batch", [(np.float32, 64), (np.float64, 64),
                                         (np.float32, 1171)])
def test_kernel_lowers_to_triton_for_cuda(dtype, batch):
    """Every operation of the solve has a Triton lowering (no GPU needed):
    one kernel per side for a small call, and for a large one (at least
    COMPACT_MIN_ELEMENTS per side) per side a first pass, a kernel per
    buffer size and one over all elements."""
    limits = js.JointLimits.iiwa7(0.05).astype(dtype)
    p = jnp.zeros((batch, 7), dtype)
    f = jax.jit(lambda p: js.safe_acceleration_range(limits, dtype(0.05), p, p, p,
                                                     solver=js.Solver(kernel="pallas")))
    text = f.trace(p).lower(lowering_platforms=("cuda",)).as_text()
    if p.size < search.COMPACT_MIN_ELEMENTS:
        kernels = 1
    else:
        kernels = 2 + len({int(np.ceil(k * p.size)) for k in search.COMPACT_FRACTIONS_KERNEL})
    assert text.count("__gpu$xla.gpu.triton") == 2 * kernels
