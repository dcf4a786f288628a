"""Safe ranges for the next acceleration setpoint of each joint.

Given a joint state ``(pos, vel, acc)`` at a decision step and ``dt`` (s)
between steps, :func:`safe_acceleration_range` returns ``(acc_lo, acc_hi)``
such that every next setpoint in the range keeps the joint inside all its
limits *in continuous time* over the coming interval, and leaves it in a state
from which a safe range exists again.

The public functions validate their input eagerly, flatten every operand to
one shape and solve each side: the upper end on the limits as they are, the
lower end on the mirrored joint (:mod:`jaxsafe.certificates` says what
accepts a setpoint and why the range has no dead ends, :mod:`jaxsafe.search`
how its ends are found, :mod:`jaxsafe.tolerances` the tolerances).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsafe.certificates import Side, residual, sides
from jaxsafe.kinematics import step
from jaxsafe.limits import JointLimits, _check_dt, _is_concrete
from jaxsafe.search import (
    COMPACT_MIN_ELEMENTS,
    DEFAULT_SOLVER,
    Solver,
    _has_cuda,
    check_solver,
    compacted,
    flattening_rule,
    solver_of,
    upper_end,
)
from jaxsafe.tolerances import FEASIBILITY_TOL

__all__ = [
    "Solver",
    "Status",
    "safe_acceleration_range",
    "safe_acceleration_range_with_status",
    "safe_velocity_range",
    "safe_position_range",
    "action_to_acceleration",
    "acceleration_to_action",
]


class Status:
    """Bit flags returned per joint by :func:`safe_acceleration_range_with_status`.

    ``OK``: the range is safe. ``UPPER_UNRECOVERABLE`` / ``LOWER_UNRECOVERABLE``:
    no setpoint keeps an upper / lower limit (the state was already outside
    what is recoverable); the range collapses to the strongest correction the
    jerk allows, unless that breaks the other side's limits worse than the
    other side's own end breaks this side's (then to that end; see
    :func:`_recovery_choice`). ``EMPTY``: each side alone is recoverable but
    not both; the range collapses to whichever side's end breaks the other
    side less; where that end is accepted by both sides, the range is that
    point and the status OK (session 37). ``NONFINITE``: an input was NaN or
    infinite; the range collapses to the current acceleration clipped into
    the acceleration limits (0 if that is not finite either).
    ``NOT_PARKABLE`` (only from :func:`jaxsafe.chatter_acceleration_range_with_status`,
    and :func:`jaxsafe.tight_acceleration_range_with_status` where it takes that range):
    no park-and-chatter continuation keeps the limits (or the state is not
    finite); the base range was returned, with its own flags beside this one.
    """

    OK = 0
    UPPER_UNRECOVERABLE = 1
    LOWER_UNRECOVERABLE = 2
    EMPTY = 4
    NONFINITE = 8
    NOT_PARKABLE = 16


def _flat_operands(shape, *operands):
    """Every operand broadcast to ``shape``, flattened to 1-D, behind a barrier.

    Both measured on XLA:CPU with per-joint limit arrays (``4096 x 7``,
    ``benchmarks/safety_campaign.py``); nothing changes in the values:

    * flat: with a trailing axis of 7 joints the fused solve is a loop nest
      whose innermost loop runs 7 times, and whether LLVM vectorizes it
      depended on the surrounding program (scalar code there, 8x the time);
      one flat loop is vectorized 8 wide.
    * barrier: inside a ``lax.scan`` (a rollout, a training step), XLA hoists
      every subexpression of the limits alone out of the loop and feeds each
      to the solve as its own array (over 1000 of them, streamed from memory
      every step). Past the barrier everything counts as depending on the
      state, so only the limits' per-side arrays enter the solve.
    """
    flat = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, shape).reshape(-1), operands)
    return jax.lax.optimization_barrier(flat)


# The joint-major layout (:func:`_joint_major_operands`): each joint's batch
# split into this many rows where the batch size allows (else 2, else 1), so
# that XLA:CPU's parallel partitions of the outer dimension balance across
# cores (7 rows over 2 cores split 4:3). The first pass on 4096 x 7 reachable
# 4 Hz float32 states, side fields one per row (scratch timing, 2-core AMD
# EPYC, session 38): 0.485 ms on 7 rows of 4096, 0.425 on 14 of 2048 and 28
# of 1024, 0.433 on 56 of 512; on the flat layout's materialized operands
# 0.61 ms, and materializing them took 0.68 ms more.
JOINT_MAJOR_SPLITS = (4, 2, 1)
# The joint-major layout only where each row holds at least this many states:
# its inner loop, over a row's columns, is what XLA:CPU vectorizes (8 float32
# lanes of AVX2), and a row of a few states (a batch of one robot with a very
# long last axis, say) would leave it a short scalar loop. Below it the flat
# layout runs; the layout was measured only at 1024 states per row and up.
JOINT_MAJOR_MIN_COLS = 64
# Whether :func:`_range_from_sides` may take the joint-major layout (a switch
# for benchmarks/kernels.py's peers; read when a function is traced, so clear
# jax's caches when changing it).
JOINT_MAJOR = True


def _batch_constant(leaf, shape) -> bool:
    """Whether ``leaf``, broadcast to ``shape``, is the same for every batch
    index (it varies at most along the last axis, the joints)."""
    dims = (1,) * (len(shape) - np.ndim(leaf)) + tuple(np.shape(leaf))
    return all(d == 1 for d in dims[:-1])


def _joint_major_operands(shape, upper: Side, lower: Side, dt, pos, vel, acc):
    """The operands in the joint-major layout, behind a barrier, and the map
    back: ``(operands, undo)``.

    The state (``shape = (*batch, joints)``) becomes ``(rows, cols)``, row
    ``h * joints + j`` holding joint ``j`` of the ``h``-th of ``k`` parts of
    the batch (``k`` from :data:`JOINT_MAJOR_SPLITS`); each side field,
    constant over the batch, becomes one value per row, ``(rows, 1)``, as
    does ``dt`` (constant over the batch too: the sides depend on it). XLA:CPU
    then runs the elementwise solve as a loop nest whose
    inner loop, over a row's columns, is vectorized with the side fields
    loaded once per row, instead of streaming every side field broadcast to
    every element (:func:`_flat_operands`). Nothing changes in the algorithm;
    the values are the flat layout's up to the rounding of the compiled code
    (1 of the 28 672 first-pass ends of the states above differed, by one
    ulp). ``undo(*ys)`` maps outputs in the layout back to ``shape``, stacked
    behind a barrier first: transposed one by one, each transpose was fused
    into the elementwise program that makes its output, which then ran once
    per output (the range on 4096 x 7 reachable 4 Hz float32 states 4.71
    against 4.07 ms; scratch timing, 2-core AMD EPYC, session 38).
    """
    *batch, joints = shape
    count = int(np.prod(batch))
    k = _splits(count)
    rows, cols = k * joints, count // k

    def per_row(v):  # constant over the batch: one value per row
        v = jnp.broadcast_to(jnp.reshape(v, np.shape(v)[-1:]), (joints,))
        return jnp.tile(v, k).reshape(rows, 1)

    def laid_out(v):
        v = jnp.broadcast_to(v, shape).reshape(k, cols, joints)
        return v.transpose(0, 2, 1).reshape(rows, cols)

    def back(y):
        return y.reshape(k, joints, cols).transpose(0, 2, 1).reshape(shape)

    def undo(*ys):
        stacked = jax.lax.optimization_barrier(jnp.stack([y.astype(ys[0].dtype) for y in ys]))
        return tuple(back(z).astype(y.dtype) for z, y in zip(stacked, ys))

    dt = per_row(dt)
    upper, lower = jax.tree_util.tree_map(per_row, (upper, lower))
    operands = (upper, lower, dt, laid_out(pos), laid_out(vel), laid_out(acc))
    return jax.lax.optimization_barrier(operands), undo


def _splits(count: int) -> int:
    """The parts of a batch of ``count`` states (:data:`JOINT_MAJOR_SPLITS`)."""
    return next(k for k in JOINT_MAJOR_SPLITS if count % k == 0)


def _use_joint_major(shape, upper: Side, lower: Side, dt, solver: Solver) -> bool:
    """Whether :func:`_range_from_sides` lays its operands out joint-major:
    a batch of states, at least :data:`JOINT_MAJOR_MIN_COLS` to a row, with
    the side fields and ``dt`` constant over it (limits per joint, one dt),
    XLA's program in a process without CUDA (where it was measured; the
    Pallas kernels take 1-D operands of one length, and a CUDA host's CPU
    calls keep the flat layout), and a compacted solve: at least
    ``COMPACT_MIN_ELEMENTS`` elements with ``solver.compact``. Under
    ``jax.vmap`` it is chosen per copy, and the solver's vmap rule
    (``search.flattening_rule``) broadcasts the side fields back to every
    element, so there the layout only costs its transposes.

    Only the compacted solve: there each pass is one loop kernel
    (``search._one_kernel``). XLA's compile of the plain unrolled program on
    the layout's two operand shapes, ``(rows, cols)`` and ``(rows, 1)``,
    grew a process from 0.6 to 10.3 GB in 3.5 minutes on a small batch of
    ``tests/test_api.py`` without finishing (2-core AMD EPYC, jaxlib 0.10.2,
    session 38); the plain program is the flat layout's, as before.
    """
    on_xla_cpu = solver.kernel in ("xla", "auto") and not _has_cuda()
    count = int(np.prod(shape[:-1]))
    leaves = jax.tree_util.tree_leaves((upper, lower, dt))
    return (JOINT_MAJOR and on_xla_cpu and solver.compact and len(shape) >= 2
            and count // _splits(count) >= JOINT_MAJOR_MIN_COLS
            and int(np.prod(shape)) >= COMPACT_MIN_ELEMENTS
            and all(_batch_constant(v, shape) for v in leaves))


def _check_inputs(limits: JointLimits, dt, **state) -> tuple[int, ...]:
    """Eager validation (outside jit): types, dt, and broadcastable shapes.

    Returns the shape that state, dt and limits broadcast to."""
    if not isinstance(limits, JointLimits):
        raise ValueError(f"limits must be a JointLimits, got {type(limits).__name__}")
    _check_dt(dt)
    shapes = {name: np.shape(value) for name, value in state.items()}
    shapes["dt"] = np.shape(dt)
    shapes["limits"] = np.broadcast_shapes(*(np.shape(v) for v in vars(limits).values()))
    try:
        shape = np.broadcast_shapes(*shapes.values())
    except ValueError:
        desc = ", ".join(f"{k}{v}" for k, v in shapes.items())
        raise ValueError(f"shapes do not broadcast: {desc}") from None
    for name, value in state.items():
        if _is_concrete(value) and not np.issubdtype(np.asarray(value).dtype, np.number):
            raise ValueError(f"{name} must be numeric, got dtype {np.asarray(value).dtype}")
    return shape


def _float_dtype(*xs):
    dtype = jnp.result_type(*xs)
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


def safe_acceleration_range_with_status(limits: JointLimits, dt, pos, vel, acc, *,
                                        unroll: bool | None = None,
                                        solver: Solver | None = None):
    """Safe range of the next acceleration setpoint, and a status per joint.

    Args:
      limits: :class:`JointLimits`, fields broadcastable to ``(..., n_joints)``.
      dt: time between decision steps (s), scalar or broadcastable array, > 0.
      pos, vel, acc: the joint state at the current decision step (rad, rad/s,
        rad/s^2), broadcastable to ``(..., n_joints)``.
      unroll: how XLA runs the root finder's iterations (not where
        ``solver.kernel`` picks the Pallas kernel): ``True``, unrolled,
        the fastest call (one fused kernel) but a long compile, much longer
        inside a ``lax.scan``; ``False``, as a loop, for ranges computed inside
        scans (rollouts, environment steps), where it compiles many times
        faster; ``None``, ``solver.unroll``. The same iterations, but
        rounding can differ between the two programs and steer the search
        to another accepted end (:data:`jaxsafe.rollout.rolled_range`).
      solver: how the root finder runs (:class:`Solver`; ``None``, its
        defaults); ``unroll``, where given, overrides its field.

    Returns:
      ``(acc_lo, acc_hi, status)``: any setpoint in ``[acc_lo, acc_hi]``
      reached linearly over ``dt`` keeps every limit at every instant of the
      interval and leaves a state whose range is again non-empty, as long as
      ``status == Status.OK``; otherwise see :class:`Status`. The dtype
      follows the state (float32 or float64); ``status`` is int32.

    Scope of the guarantee: verified (not proven) for states reached from
    rest inside the limits by setpoints inside the range
    (:mod:`jaxsafe.certificates`, "Why no dead ends"). Status OK alone
    does not imply it: at 1 Hz some states that such rollouts do not reach
    have a range wider than exact,
    whose end leads to a state with no safe setpoint
    (``tests/test_safety.py``, an ``xfail`` test).
    """
    _check_inputs(limits, dt, pos=pos, vel=vel, acc=acc)
    return _range_with_status(limits, dt, pos, vel, acc, solver=solver_of(solver, unroll))


# Jitted once per input signature, so that a call outside jit (eager, or under
# a bare vmap) is one cached program instead of thousands of ops dispatched one
# by one: eager calls took 6-10 s each, and a bare vmap 230-270 s (a compile
# for each batched jnp helper) on the 2-core CPU. Inside a caller's jit it is
# inlined, so the program is the same.
@functools.partial(jax.jit, static_argnames="solver")
def _range_with_status(limits: JointLimits, dt, pos, vel, acc, solver: Solver = DEFAULT_SOLVER):
    dtype = _float_dtype(pos, vel, acc)
    pos, vel, acc = (jnp.asarray(v, dtype) for v in (pos, vel, acc))
    dt = jnp.asarray(dt, dtype)
    upper, lower = sides(limits, dt, dtype)
    return _range_from_sides(upper, lower, dt, pos, vel, acc, solver)


def _paired(upper: Side, lower: Side, dt, pos, vel, acc):
    """Both sides' operands as one solve's: ``(side, dt, pos, vel, acc)``
    of twice the length along the first axis (twice the rows of the
    joint-major layout), the lower side's (the mirrored state) after the
    upper side's. Materialized (a barrier): a concatenation fused into the
    solve is re-selected at every use of its operand."""
    cat = lambda up, low: jnp.concatenate([up, low])  # noqa: E731
    return jax.lax.optimization_barrier(
        (jax.tree_util.tree_map(cat, upper, lower), cat(dt, dt), cat(pos, -pos),
         cat(vel, -vel), cat(acc, -acc)))


def _pair_ends(upper: Side, lower: Side, dt, pos, vel, acc, solver: Solver):
    """``(hi, -lo, hi flagged, lo flagged)`` on the flat or the joint-major
    layout's operands (:func:`_flat_operands`, :func:`_joint_major_operands`).

    Where the loop is rolled, one solve over both sides (:func:`_paired`):
    the program holds the solve once instead of twice, half its size, with
    the same values bit for bit (``tests/test_api.py``, ``-m slow``). Compiles measured on
    the 2-core Intel Xeon, session 23: a tiny 2-device training (the
    settings of ``tests/test_train.py``) 114 s against 204 s; the range alone
    on 4096 x 7 reachable 4 Hz states 4.0 / 4.2 s against 6.2 / 5.6 s
    (float32 / float64, ``benchmarks/solver_variants.py``, results
    ``solver_variants_cpu_s23*``).

    Unrolled, a solve per side, each compacted where it is large enough
    (:func:`jaxsafe.search.solve`). One compacted solve over both sides
    compiled in half the time (the range on 4096 x 7 reachable 4 Hz states
    in 18 to 20 s against 32 to 35 s) but ran at 0.95x (8.42 against 8.04 ms
    float32, 13.86 against 12.94 ms float64, one process, interleaved,
    2-core AMD EPYC, session 34; the concatenated operands are extra memory
    traffic), and the Pallas kernel over both at 0.95x too (7.6e8 against
    8.0e8 float32 joint evaluations per second at 4194304 x 7, H100,
    ``benchmarks/throughput.py``). The plain unrolled program over both ran
    at half the speed of a solve per side (9.9e5 against 1.9e6 float32 joint
    evaluations per second at 512 x 7, same benchmark): XLA:CPU runs the two
    sides' kernels on two cores at once.
    """
    if not solver.unroll:
        n = pos.shape[0]
        ends, bad = upper_end(solver, *_paired(upper, lower, dt, pos, vel, acc))
        ends, bad = jax.lax.optimization_barrier(jnp.stack([ends, bad]))
        return ends[:n], ends[n:], bad[:n], bad[n:]
    hi, bad_hi = upper_end(solver, upper, dt, pos, vel, acc)
    neg_lo, bad_lo = upper_end(solver, lower, dt, -pos, -vel, -acc)
    # One array for both ends and both flags, behind a barrier: see Solver.unroll.
    # In this order: stacked as (hi, -lo, flags) the solve ran 1.8x slower
    # (scratch timing, 100 to 113 against 56 ms, 4096 x 7 float64, session 23).
    hi, bad_hi, neg_lo, bad_lo = jax.lax.optimization_barrier(
        jnp.stack([hi, bad_hi, neg_lo, bad_lo]))
    return hi, neg_lo, bad_hi, bad_lo


@functools.cache  # one per solver: a custom_vmap made once is traced once
def _vmappable_ends(solver: Solver):
    """:func:`_pair_ends` whose vmap flattens the batch into its elements
    (the solves are elementwise): an environment stepped by ``jax.vmap``
    computes its joints' ranges in a solve per side over all copies, which
    compacts where it is large enough (:func:`jaxsafe.search.solve`:
    ``COMPACT_MIN_ELEMENTS``, 1171 copies of 7 joints). Before session 34
    vmapped calls compacted whatever their size, at the solver's own vmap
    rule; a small batch now keeps the plain program, which compiles
    faster: the test suite's kill-and-resume training (a few environments)
    set up in 72 to 75 s against 79 to 117 s (2-core AMD EPYC, session 34
    against 33). Its derivative is that of :func:`_pair_ends`
    on the same operands."""

    @jax.custom_jvp
    @jax.custom_batching.custom_vmap
    def ends(*operands):
        return _pair_ends(*operands, solver=solver)

    ends.def_vmap(flattening_rule(ends))

    @ends.defjvp
    def _jvp(primals, tangents):
        return jax.jvp(lambda *a: _pair_ends(*a, solver=solver), primals, tangents)

    return ends


def _recovery_choice(upper: Side, lower: Side, dt, pos, vel, acc, lo, hi):
    """Which end a collapsed range takes: 1.0 for ``lo``, 2.0 for ``hi``,
    0.0 for a tie (then the rule of :class:`Status` without this choice);
    3.0 / 4.0 where that end is also accepted by both sides at the lowest
    level, ``FEASIBILITY_TOL / 2`` (so at every level; a tie of such ends
    gives 3.0).

    ``lo`` and ``hi`` are the two sides' ends (a flagged side's end is its
    strongest correction). Each is scored by the larger of the two sides'
    residuals there (:func:`jaxsafe.certificates.residual`: the worst predicted
    violation, a fraction of the span); the smaller score wins. Without it,
    a state that each side could handle alone but not both (an EMPTY range
    off the states the rollouts from rest reach) collapsed to the midpoint of
    two ends that each side needed: at 4.9 Hz one such joint then broke
    ``vel_min`` by 0.07 of its span, and the strongest corrections that
    followed broke ``pos_max`` by 10 spans, where taking the lower side's end
    breaks ``pos_max`` by 1.5e-8 of the span (``benchmarks/safety_campaign.py
    --start moving``, replay ``1:337``).
    """

    def score(x):
        return jnp.maximum(residual(upper, dt, pos, vel, acc, x),
                           residual(lower, dt, -pos, -vel, -acc, -x))

    s_lo, s_hi = score(lo), score(hi)
    choice = jnp.where(s_lo < s_hi, 1.0, jnp.where(s_hi < s_lo, 2.0, 0.0))
    # Plus 2 where the chosen end is accepted by both sides at the lowest
    # level, tol / 2 (then at every level; search._solve_elementwise): a
    # point of the safe range, so an EMPTY range that collapses to it is not
    # empty (its status is OK). A tie of accepted ends takes ``lo``: session
    # 39's float32 shared-limits campaign collapsed ranges whose two ends
    # (2 ulps apart, ``lo`` above ``hi``) both score 1.91e-6 against the
    # level 3.8e-6, and reported them EMPTY because a tie was never marked
    # (``tests/test_safety.py``).
    # Both scores compared (a NaN score is never accepted, nor a tie with it).
    level = 0.5 * FEASIBILITY_TOL[np.dtype(lo.dtype)]
    choice = jnp.where((choice == 0.0) & (s_lo <= level) & (s_hi <= level), 1.0, choice)
    accepted = jnp.minimum(s_lo, s_hi) <= level
    return (choice + jnp.where(accepted & (choice > 0), 2.0, 0.0)).astype(lo.dtype)


@functools.cache  # one per chunk: a custom_vmap made once is traced once
def _vmappable_choice(chunk: int):
    """``choice(collapse, upper, lower, dt, pos, vel, acc, lo, hi)``:
    :func:`_recovery_choice` where ``collapse``, 0.0 elsewhere, computed only
    for the collapsed elements (:func:`jaxsafe.search.compacted`) and not at
    all where none collapses (a ``cond``). Its vmap flattens the batch into
    its elements, as the solver's does: a plain ``cond`` under ``vmap``
    runs both branches for every element (an environment stepped by
    ``jax.vmap`` would score every joint at every step). Measured on this
    2-core CPU (``benchmarks/env_throughput.py --tasks velocity_kinematic
    --envs 2048 --steps 200 --freq 20``, 4 runs each, interleaved): medians
    1.46e5 decision steps/s against 1.42e5 before the choice existed, inside
    the noise (single runs ranged 0.98e5 to 1.63e5).
    No derivative (a zero tangent): the choice is piecewise constant.
    """

    @jax.custom_jvp
    @jax.custom_batching.custom_vmap
    def choice(collapse, *operands):
        zeros = jnp.zeros_like(operands[-1])
        return jax.lax.cond(
            collapse.any(),
            lambda: compacted(collapse, operands, _recovery_choice, zeros, chunk),
            lambda: zeros)

    choice.def_vmap(flattening_rule(choice))

    @choice.defjvp
    def _zero_tangent(primals, tangents):
        out = choice(*primals)
        return out, jnp.zeros_like(out)

    return choice


def _range_from_sides(upper: Side, lower: Side, dt, pos, vel, acc,
                      solver: Solver = DEFAULT_SOLVER):
    """:func:`_range_with_status` on sides prepared by :func:`sides`.

    For callers that evaluate many states under the same limits and dt (the
    lookahead range's root finding): the sides, with their brake-scale
    bisection, are then computed once. ``pos, vel, acc`` are in the sides'
    dtype; every operand broadcasts to one shape; ``solver`` a validated
    :class:`Solver`.
    """
    if solver.unroll is None:  # the default loop, resolved (internal callers' DEFAULT_SOLVER)
        solver = check_solver(solver)
    shape = jnp.broadcast_shapes(pos.shape, vel.shape, acc.shape, dt.shape, upper.a_max.shape)
    if _use_joint_major(shape, upper, lower, dt, solver):
        (upper, lower, dt, pos, vel, acc), undo = _joint_major_operands(
            shape, upper, lower, dt, pos, vel, acc)
    else:
        upper, lower, pos, vel, acc, dt = _flat_operands(shape, upper, lower, pos, vel, acc, dt)
        undo = lambda *ys: tuple(y.reshape(shape) for y in ys)  # noqa: E731

    finite = jnp.isfinite(pos) & jnp.isfinite(vel) & jnp.isfinite(acc) & jnp.isfinite(dt)
    pos_s, vel_s, acc_s = (jnp.where(finite, v, 0.0) for v in (pos, vel, acc))
    hi, neg_lo, bad_hi, bad_lo = _vmappable_ends(solver)(upper, lower, dt, pos_s, vel_s, acc_s)
    lo = -neg_lo
    bad_hi, bad_lo = bad_hi > 0, bad_lo > 0
    empty = (lo > hi) & ~bad_hi & ~bad_lo

    # Recovery: where a side is unrecoverable its solver already returned the
    # strongest correction (the jerk-limited bottom for the upper side).
    both = bad_hi & bad_lo
    recovery = jnp.where(bad_hi, hi, lo)
    recovery = jnp.where(both, jnp.where(vel_s > 0, hi, lo), recovery)
    recovery = jnp.where(empty, 0.5 * (lo + hi), recovery)
    collapse = bad_hi | bad_lo | empty
    # Which end; the choice carries no derivative, the end it picks does.
    choice = _vmappable_choice(solver.chunk)(collapse, upper, lower, dt, pos_s, vel_s, acc_s,
                                             lo, hi)
    # A choice accepted by both sides (3.0 / 4.0) is a safe point: an EMPTY
    # range collapsed to it is OK. Session 37: the float32 GPU campaign's
    # last EMPTY step, a range 37 ulps wide, where one side's closed-form
    # point (half its bracket below the root) fell below the other's end.
    both_accept = choice >= 3.0
    choice = jnp.where(both_accept, choice - 2.0, choice)
    empty = empty & ~both_accept
    recovery = jnp.where(choice == 1.0, lo, jnp.where(choice == 2.0, hi, recovery))
    lo = jnp.where(collapse, recovery, lo)
    hi = jnp.where(collapse, recovery, hi)

    fallback = jnp.clip(jnp.where(jnp.isfinite(acc), acc, 0.0), -lower.a_max, upper.a_max)
    lo = jnp.where(finite, lo, fallback)
    hi = jnp.where(finite, hi, fallback)
    status = (bad_hi.astype(jnp.int32) * Status.UPPER_UNRECOVERABLE
              + bad_lo.astype(jnp.int32) * Status.LOWER_UNRECOVERABLE
              + empty.astype(jnp.int32) * Status.EMPTY)
    status = jnp.where(finite, status, Status.NONFINITE)
    return undo(lo, hi, status)  # status as lo's dtype on the way: small integers, exact


def safe_acceleration_range(limits: JointLimits, dt, pos, vel, acc, *,
                            unroll: bool | None = None, solver: Solver | None = None):
    """Safe range ``(acc_lo, acc_hi)`` of the next acceleration setpoint (rad/s^2).

    See :func:`safe_acceleration_range_with_status` for arguments and the
    guarantee; this variant drops the status.
    """
    lo, hi, _ = safe_acceleration_range_with_status(limits, dt, pos, vel, acc, unroll=unroll,
                                                    solver=solver)
    return lo, hi


def safe_velocity_range(limits: JointLimits, dt, pos, vel, acc):
    """Safe range of the velocity at the next decision step (rad/s).

    The next velocity ``vel + dt (acc + acc_next) / 2`` is increasing and affine
    in the setpoint, so mapping an action linearly over this range is the same
    as mapping it over the acceleration range (paper, section IV-C).
    """
    lo, hi = safe_acceleration_range(limits, dt, pos, vel, acc)
    return step(pos, vel, acc, lo, dt)[1], step(pos, vel, acc, hi, dt)[1]


def safe_position_range(limits: JointLimits, dt, pos, vel, acc):
    """Safe range of the position at the next decision step (rad); see above."""
    lo, hi = safe_acceleration_range(limits, dt, pos, vel, acc)
    return step(pos, vel, acc, lo, dt)[0], step(pos, vel, acc, hi, dt)[0]


def action_to_acceleration(action, acc_lo, acc_hi):
    """Paper eq. (5): ``acc_lo + (1 + action) / 2 (acc_hi - acc_lo)``.

    ``action`` is clipped into [-1, 1] first, so any policy output is safe, and
    the result into ``[acc_lo, acc_hi]``.
    """
    action = jnp.clip(action, -1.0, 1.0)
    # The clip keeps rounding from stepping outside the range at its ends.
    return jnp.clip(acc_lo + 0.5 * (1.0 + action) * (acc_hi - acc_lo), acc_lo, acc_hi)


def acceleration_to_action(acc_next, acc_lo, acc_hi):
    """Inverse of :func:`action_to_acceleration`; 0 where the range is a point."""
    width = acc_hi - acc_lo
    ok = width > 0
    return jnp.where(ok, 2.0 * (acc_next - acc_lo) / jnp.where(ok, width, 1.0) - 1.0, 0.0)
