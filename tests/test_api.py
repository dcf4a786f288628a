"""The public API: shapes, dtypes, transforms, status, eager errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsafe as js
from jaxsafe import search, xla_flags

DT = 0.05
LIM = js.JointLimits.iiwa7(DT)
# Each new shape or transform compiles the unrolled solve again (30 to 50 s on
# CI's CPU), so tests share two: eager calls at BATCH, and one jit of the
# status variant at (7,).
BATCH = (3, 5, 7)
_jitted_with_status = jax.jit(js.safe_acceleration_range_with_status)


def test_from_rest_the_range_is_symmetric_and_within_jerk_and_acc():
    z = np.zeros(7)
    lo, hi = js.safe_acceleration_range(LIM, DT, z, z, z)
    np.testing.assert_allclose(lo, -hi, rtol=0, atol=1e-12)
    assert (hi <= np.minimum(LIM.jerk_max * DT, LIM.acc_max) + 1e-12).all()
    assert (hi > 0).all()


def test_published_anchor_4hz_from_rest():
    # ../shared/FACTS.md: exact range from rest at 4 Hz, joint 1, is +-9.81.
    lim = js.JointLimits.iiwa7(0.25)
    z = np.zeros(7)
    _, hi = js.safe_acceleration_range(lim, 0.25, z, z, z)
    assert abs(float(hi[0]) - 9.81) < 0.01


def test_broadcasting_over_leading_batch_axes_and_dt_array():
    key = jax.random.PRNGKey(0)
    pos = jax.random.uniform(key, BATCH, minval=-1, maxval=1)
    z = jnp.zeros(BATCH)
    lo, hi = js.safe_acceleration_range(LIM, DT, pos, z, z)
    assert lo.shape == hi.shape == BATCH
    dts = jnp.full((3, 1, 1), DT)
    lo2, hi2 = js.safe_acceleration_range(LIM, dts, pos, z, z)
    np.testing.assert_allclose(lo2, lo)
    np.testing.assert_allclose(hi2, hi)


def test_jit_and_vmap_agree_with_eager():
    pos = jnp.linspace(-2.5, 2.5, int(np.prod(BATCH))).reshape(BATCH)
    vel = np.full(BATCH, 0.7)  # numpy: jnp.full of a Python float is weakly typed,
    acc = np.full(BATCH, -2.0)  # a program of its own
    eager = js.safe_acceleration_range_with_status(LIM, DT, pos, vel, acc)
    rows = [_jitted_with_status(LIM, DT, p, v, a) for p, v, a in
            zip(*(x.reshape(-1, 7) for x in (pos, vel, acc)))]  # one compile, at (7,)
    jitted = [np.stack(part).reshape(BATCH) for part in zip(*rows)]
    vmapped = jax.vmap(js.safe_acceleration_range, in_axes=(None, None, 0, 0, 0))(
        LIM, DT, pos, vel, acc)
    for a, b in zip(eager, jitted):
        np.testing.assert_allclose(a, b)
    for a, c in zip(eager, vmapped):
        np.testing.assert_allclose(a, c)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_dtype_follows_the_state(dtype):
    z = jnp.zeros(7, dtype)
    lo, hi, status = js.safe_acceleration_range_with_status(LIM, DT, z, z, z)
    assert lo.dtype == hi.dtype == dtype
    assert status.dtype == jnp.int32


def test_action_mapping_and_inverse():
    lo, hi = jnp.array([-2.0, 1.0]), jnp.array([4.0, 1.0])
    a = js.action_to_acceleration(jnp.array([0.5, 0.3]), lo, hi)
    np.testing.assert_allclose(a, [2.5, 1.0])
    np.testing.assert_allclose(js.acceleration_to_action(a, lo, hi), [0.5, 0.0])
    clipped = js.action_to_acceleration(jnp.array([7.0, -9.0]), lo, hi)
    np.testing.assert_allclose(clipped, [4.0, 1.0])


def test_velocity_and_position_ranges_are_the_images_of_the_acceleration_range():
    pos, vel, acc = np.full(7, 0.3), np.full(7, 0.5), np.full(7, 1.0)
    lo, hi = js.safe_acceleration_range(LIM, DT, pos, vel, acc)
    vlo, vhi = js.safe_velocity_range(LIM, DT, pos, vel, acc)
    plo, phi = js.safe_position_range(LIM, DT, pos, vel, acc)
    np.testing.assert_allclose(vlo, vel + DT * (acc + lo) / 2)
    np.testing.assert_allclose(vhi, vel + DT * (acc + hi) / 2)
    np.testing.assert_allclose(phi, pos + vel * DT + DT**2 * (2 * acc + hi) / 6)
    assert (plo <= phi).all()


def test_nonfinite_state_gives_flag_not_nan_inside_jit():
    pos = jnp.array([0.0, jnp.nan, 0.0, 0.0, jnp.inf, 0.0, 0.0])
    acc = jnp.array([0.0, 0.0, jnp.nan, 0.0, 0.0, 0.0, 3.0])
    lo, hi, status = _jitted_with_status(LIM, DT, pos, jnp.zeros(7), acc)
    assert np.isfinite(lo).all() and np.isfinite(hi).all()
    np.testing.assert_array_equal(np.asarray(status) == js.Status.NONFINITE,
                                  [False, True, True, False, True, False, False])


def test_state_beyond_a_limit_is_flagged_and_recovers_at_full_jerk():
    pos = jnp.zeros(7).at[0].set(3.2)  # above pos_max (2.967) moving up
    vel = jnp.zeros(7).at[0].set(1.0)
    lo, hi, status = js.safe_acceleration_range_with_status(LIM, DT, pos, vel, jnp.zeros(7))
    assert int(status[0]) & js.Status.UPPER_UNRECOVERABLE
    bottom = max(-float(LIM.jerk_max[0]) * DT, -15.0)
    assert float(lo[0]) == float(hi[0]) == pytest.approx(bottom)
    assert (np.asarray(status[1:]) == 0).all()


@pytest.mark.parametrize("kwargs,match", [
    (dict(dt=0.0), "dt must be > 0"),
    (dict(dt=np.nan), "dt must be finite"),
    (dict(pos=np.zeros(5)), "shapes do not broadcast"),
    (dict(limits="iiwa"), "limits must be a JointLimits"),
])
def test_bad_input_raises_eagerly(kwargs, match):
    args = dict(limits=LIM, dt=DT, pos=np.zeros(7), vel=np.zeros(7), acc=np.zeros(7))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        js.safe_acceleration_range(**args)


@pytest.mark.parametrize("solver,match", [
    (js.Solver(iterations=-1), "solver.iterations"),
    (js.Solver(iterations=2.0), "solver.iterations"),
    (js.Solver(unroll="yes"), "solver.unroll"),
    (js.Solver(unroll=0), "solver.unroll"),
    (js.Solver(kernel="gpu"), "solver.kernel"),
    (js.Solver(compact=1), "solver.compact"),
    (js.Solver(chunk=0), "solver.chunk"),
    (js.Solver(closed_form=1), "solver.closed_form"),
    (js.Solver(weights="secant"), "solver.weights"),
    ({"iterations": 14}, "solver must be a jaxsafe.Solver"),
])
def test_bad_solver_settings_raise_eagerly(solver, match):
    with pytest.raises(ValueError, match=match):
        js.safe_acceleration_range(LIM, DT, np.zeros(7), np.zeros(7), np.zeros(7),
                                   solver=solver)


def test_default_solver_takes_the_dtypes_iterations_and_weights():
    """``Solver()`` (iterations and weights None) runs DEFAULT_ITERATIONS and
    ROOT_WEIGHTS of the state's dtype: bitwise the explicit settings, float64
    (Anderson-Bjorck, 10) and float32 (Illinois, 14), on 4 Hz rollout states
    of the C path (no compile), rolled loop; and the weights matter: at 10
    iterations Illinois gives other float64 ends on some of them."""
    from jaxsafe import search

    dt = 0.25
    limits = js.JointLimits.iiwa7(dt)
    states = _c_rollout_states(limits, dt, robots=8, steps=12, seed=5)

    def ends(dtype, **settings):
        solver = js.Solver(unroll=False, **settings)
        lim = limits.astype(dtype)
        out = js.safe_acceleration_range(lim, dtype(dt), *(np.asarray(x, dtype) for x in states),
                                         solver=solver)
        return np.stack([np.asarray(o) for o in out])

    f32, f64 = np.dtype(np.float32), np.dtype(np.float64)
    # The measured defaults (search.DEFAULT_ITERATIONS' comment).
    assert search.DEFAULT_ITERATIONS == {f32: 14, f64: 10}
    assert search.ROOT_WEIGHTS == {f32: "illinois", f64: "anderson_bjorck"}
    default = {d: ends(d.type) for d in (f64, f32)}
    for d in (f64, f32):
        explicit = ends(d.type, iterations=search.DEFAULT_ITERATIONS[d],
                        weights=search.ROOT_WEIGHTS[d])
        np.testing.assert_array_equal(default[d], explicit)
    illinois = ends(np.float64, iterations=10, weights="illinois")
    assert (illinois != default[f64]).any()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_anderson_bjorck_factor_falls_back_to_a_half_and_stays_finite(dtype):
    """``1 - g_new / g_old`` where it lies in (0, 1); the Illinois half where
    it does not, where either value is not finite, and where ``|g_old|`` is
    below AB_MIN_DIVISOR; derivatives finite everywhere, zero on the half."""
    from jaxsafe import search

    floor = search.AB_MIN_DIVISOR[np.dtype(dtype)]
    g_new = np.array([-0.25, 0.5, -2.0, 0.0, np.inf, -1.0, np.nan, -1e-30, -1.0], dtype)
    g_old = np.array([-1.0, 2.0, -1.0, -1.0, 1.0, -np.inf, -1.0, floor / 2, 0.0], dtype)
    want = np.array([0.75, 0.75, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5], dtype)
    got = np.asarray(jax.jit(search._anderson_bjorck_factor)(g_new, g_old))
    np.testing.assert_array_equal(got, want)
    grads = jax.vmap(jax.grad(search._anderson_bjorck_factor, argnums=(0, 1)))(g_new, g_old)
    for grad in grads:
        assert np.isfinite(np.asarray(grad)).all(), grad
    np.testing.assert_array_equal(np.asarray(grads[0])[2:], 0)  # the half: no derivative
    np.testing.assert_allclose(np.asarray(grads[0])[:2], [1.0, -0.5], rtol=1e-6)


@pytest.mark.parametrize("flags", ["", xla_flags.FLAG, "--xla_cpu_use_fusion_emitters=true"])
def test_default_loop_is_unrolled_only_where_the_fusion_emitters_are_off(monkeypatch, flags):
    """Solver(unroll=None), the default, resolves when validated: unrolled
    only where XLA:CPU's fusion emitters are off, since with them on the
    unrolled program does not finish (jaxsafe.xla_flags.fusion_emitters_off);
    a given ``unroll`` is kept."""
    monkeypatch.setenv("XLA_FLAGS", flags)
    lo, hi = xla_flags.FLAG_VERSIONS
    version = xla_flags._jaxlib_version()
    off = flags == xla_flags.FLAG and version is not None and lo <= version < hi
    assert js.Solver().unroll is None
    assert search.check_solver(js.Solver()).unroll is off
    assert search.solver_of(None, None).unroll is off
    assert search.check_solver(js.Solver(unroll=True)).unroll is True
    assert search.check_solver(js.Solver(unroll=False)).unroll is False


def test_solver_settings_are_a_new_program_never_a_stale_trace():
    """Settings are a static argument: calls alternating between two of them
    in one process each get their own program (module attributes read at
    trace time needed jax.clear_caches() before session 26). With no
    root-finder iterations the searched ends stay at the bracket's accepted
    start, so on 1 Hz states, where every side searches, the range is
    narrower; ``unroll=`` overrides the settings' field."""
    dt = 1.0
    limits = js.JointLimits.iiwa7(dt)
    rng = np.random.default_rng(3)
    pos, vel = rng.uniform(-1.0, 1.0, (2, 32, 7))
    acc = rng.uniform(-3.0, 3.0, (32, 7))

    def width(**kw):
        lo, hi = js.safe_acceleration_range(limits, dt, pos, vel, acc, **kw)
        return np.asarray(hi - lo)

    full = width(unroll=False)
    none = width(solver=js.Solver(iterations=0), unroll=False)
    assert (none <= full + 1e-12).all() and (none < full - 1e-3).mean() > 0.5
    np.testing.assert_array_equal(width(unroll=False), full)
    np.testing.assert_array_equal(width(solver=js.Solver(iterations=0, unroll=False)), none)


def test_interpolate_matches_step_at_the_end():
    p, v, a, a1 = 0.1, -0.4, 2.0, -3.0
    p1, v1 = js.step(p, v, a, a1, DT)
    pi, vi, ai = js.interpolate(p, v, a, a1, DT, DT)
    np.testing.assert_allclose([pi, vi, ai], [p1, v1, a1])


def test_interval_extrema_match_dense_sampling():
    rng = np.random.default_rng(0)
    p, v, a, a1 = (rng.uniform(-2, 2, 500) for _ in range(4))
    ext = js.interval_extrema(p, v, a, a1, 0.3)
    s = np.linspace(0, 1, 20001)[:, None]
    pp, vv, _ = js.interpolate(p, v, a, a1, 0.3, s * 0.3)
    np.testing.assert_allclose(ext.pos_max, np.max(pp, 0), atol=1e-9)
    np.testing.assert_allclose(ext.pos_min, np.min(pp, 0), atol=1e-9)
    np.testing.assert_allclose(ext.vel_max, np.max(vv, 0), atol=1e-9)
    assert (ext.pos_max >= np.max(pp, 0) - 1e-15).all()


def test_acceptance_never_exceeds_the_tolerance():
    # Whatever the state, an accepted upper end has a residual <= tol.
    from jaxsafe import certificates, tolerances
    rng = np.random.default_rng(5)
    n = 4000
    pos = rng.uniform(-3.2, 3.2, (n, 7))
    vel = rng.uniform(-2.0, 2.0, (n, 7))
    acc = rng.uniform(-15.0, 15.0, (n, 7))
    lo, hi, status = js.safe_acceleration_range_with_status(LIM, DT, pos, vel, acc)
    upper, lower = certificates.sides(LIM, DT, jnp.float64)
    tol = tolerances.FEASIBILITY_TOL[np.dtype(np.float64)]
    ok = np.asarray(status) == 0
    r_hi = np.asarray(certificates.residual(upper, DT, pos, vel, acc, hi))
    r_lo = np.asarray(certificates.residual(lower, DT, -pos, -vel, -acc, -lo))
    assert ok.sum() > 1000
    assert (r_hi[ok] <= tol).all() and (r_lo[ok] <= tol).all()


# Slow (CI's time, session 47: about 46 s): in CI the rolled loop's paired
# solve runs in test_joint_major_layout_gives_the_c_paths_range, against the C path.
@pytest.mark.slow
def test_rolled_loop_solves_both_sides_as_a_solve_per_side_would():
    """The rolled loop's one solve over both sides (ranges._pair_ends)
    gives the ends and flags that a rolled solve of each side gives, bit for
    bit: the same elementwise program, over a longer array. States of a
    2.5 Hz bang-bang rollout (where the rolled and unrolled programs part)
    and random ones (some flagged)."""
    from helpers import actions

    from jaxsafe import certificates, ranges, search

    dt = 0.4
    limits = js.JointLimits.iiwa7(dt)
    z = jnp.zeros((16, 7))
    tr = jax.jit(lambda acts: js.rollout(limits, dt, z, z, z, acts))(
        actions("bang", 3, 60, (16, 7), switch_prob=0.1))
    rng = np.random.default_rng(7)
    pos, vel, acc = (np.concatenate([np.asarray(x)[:-1].reshape(-1, 7),
                                     rng.uniform(-s, s, (256, 7))])
                     for x, s in ((tr.pos, 3.2), (tr.vel, 2.0), (tr.acc, 15.0)))
    upper, lower = certificates.sides(limits, jnp.float64(dt), jnp.float64)
    up, low, p, v, a, dt_ = ranges._flat_operands(pos.shape, upper, lower, pos, vel, acc,
                                                  jnp.float64(dt))
    rolled = js.Solver(unroll=False)
    one = jax.jit(lambda *o: ranges._pair_ends(*o, solver=rolled))(up, low, dt_, p, v, a)
    per_side = jax.jit(search.upper_end, static_argnums=0)
    hi, bad_hi = per_side(rolled, up, dt_, p, v, a)
    neg_lo, bad_lo = per_side(rolled, low, dt_, -p, -v, -a)
    assert np.asarray(bad_hi).any() and np.asarray(bad_lo).any()  # flagged states too
    for got, want in zip(one, (hi, neg_lo, bad_hi, bad_lo)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


# The joint-major layout and the C path (jaxsafe.native) run the same
# elementwise algorithm; their ends differ only by rounding, through the root
# finder: at its float64 default (10 Anderson-Bjorck steps) every float64 end
# of 4 Hz rollouts, this test's frequency, lies within 1.4e-12 rad/s^2 of its
# root (search.DEFAULT_ITERATIONS' comment; 3e-12 at every frequency for 14
# Illinois steps before), so two ends of one root within twice that, with
# room for the residual's own rounding.
LAYOUT_ATOL = 1e-11  # rad/s^2


def _c_rollout_states(limits, dt, robots: int, steps: int, seed: int):
    """``(pos, vel, acc)``, each ``(steps * robots, 7)``: the states after
    each step of random iiwa rollouts from rest, the ranges from the C path
    (no compile) and the actions uniform in [-1, 1]."""
    from jaxsafe import native

    rng = np.random.default_rng(seed)
    pos = vel = acc = np.zeros((robots, 7))
    out = []
    for _ in range(steps):
        lo, hi = native.safe_acceleration_range(limits, dt, pos, vel, acc)
        nxt = np.asarray(js.action_to_acceleration(rng.uniform(-1, 1, lo.shape), lo, hi))
        pos, vel = (np.asarray(x) for x in js.step(pos, vel, acc, nxt, dt))
        acc = nxt
        out.append((pos, vel, acc))
    return tuple(np.concatenate([o[i] for o in out]) for i in range(3))


def test_joint_major_layout_gives_the_c_paths_range(monkeypatch):
    """ranges._joint_major_operands (per-joint limits, a batch of states) on
    compacted calls against the C path, which evaluates each state alone
    (2 x 1280 x 7 states of 4 Hz rollouts, some of them perturbed past what
    is recoverable): the same range up to LAYOUT_ATOL and the same status,
    unbatched with two batch axes and vmapped over the first (each copy 8960
    elements, at least COMPACT_MIN_ELEMENTS; the vmap rule flattens operands
    of shapes (rows, 1) and (rows, cols)). Limits per state, a single state,
    a batch below COMPACT_MIN_ELEMENTS or a solver that does not compact
    keep the flat layout. The rolled loop (one solve over both sides,
    ranges._paired, on the layout's rows), two compiles of about 16 s here:
    the unrolled range compiles in about 50 s, and test_compact's large
    unbatched calls already run this layout unrolled against the plain
    program's flat one."""
    from jaxsafe import native, ranges

    dt = 0.25
    limits = js.JointLimits.iiwa7(dt)
    shape = (2, 1280, 7)
    assert 1280 * 7 >= search.COMPACT_MIN_ELEMENTS > 64 * 7
    pos, vel, acc = _c_rollout_states(limits, dt, 128, 20, seed=3)
    vel[::97] *= 1.5  # some states past what is recoverable: flagged sides
    state = tuple(x.reshape(shape) for x in (pos, vel, acc))
    lo_c, hi_c, st_c = native.safe_acceleration_range_with_status(limits, dt, *state)
    assert (st_c != 0).any() and (st_c == 0).mean() > 0.9
    fn = lambda p, v, a: js.safe_acceleration_range_with_status(  # noqa: E731
        limits, dt, p, v, a, solver=js.Solver(kernel="xla", unroll=False))
    laid_out = []  # the shapes the layout was taken for, as traced
    layout = ranges._joint_major_operands
    monkeypatch.setattr(ranges, "_joint_major_operands",
                        lambda shape, *a: laid_out.append(shape) or layout(shape, *a))
    for f, traced in ((jax.jit(fn), shape), (jax.jit(jax.vmap(fn)), shape[1:])):
        lo, hi, st = (np.asarray(x) for x in f(*state))
        assert laid_out.pop() == traced and not laid_out
        np.testing.assert_array_equal(st, st_c)
        np.testing.assert_allclose(lo, lo_c, rtol=0, atol=LAYOUT_ATOL)
        np.testing.assert_allclose(hi, hi_c, rtol=0, atol=LAYOUT_ATOL)
    dt_ = jnp.float64(dt)
    upper, lower = ranges.sides(limits, dt_, jnp.float64)
    xla = js.Solver(kernel="xla")
    assert ranges._use_joint_major(shape, upper, lower, dt_, xla)
    assert not ranges._use_joint_major((7,), upper, lower, dt_, xla)
    assert not ranges._use_joint_major((64, 7), upper, lower, dt_, xla)
    # one state to a row of the layout: its inner loop would be one long
    assert not ranges._use_joint_major((1, 9000), upper, lower, dt_, xla)
    assert not ranges._use_joint_major(shape, upper, lower, dt_, js.Solver(kernel="pallas"))
    assert not ranges._use_joint_major(shape, upper, lower, dt_,
                                       js.Solver(kernel="xla", compact=False))
    per_state = upper._replace(p_lim=jnp.broadcast_to(upper.p_lim, shape))
    assert not ranges._use_joint_major(shape, per_state, lower, dt_, xla)
    assert not ranges._use_joint_major(shape, upper, lower, jnp.full(shape[:-1] + (1,), dt_), xla)
