"""The C path (jaxsafe.native): equal to JAX float64, safe in continuous time, eager errors.

JAX's jitted float64 result depends on the CPU: XLA contracts multiply-adds
into FMAs where the ISA has them and its algebraic simplifier rewrites some
expressions, each changing the last bits; where the root finder's accept test
sits within those bits of its threshold the two paths take different
iterations. The equality test therefore compares with JAX evaluated exactly
as written (those rewrites off, in a subprocess: tests/native_reference.py),
which is what the C code ports operation by operation.
"""

from __future__ import annotations

import os
import pathlib
import re
import shutil
import subprocess
import sys

import jax
import numpy as np
import pytest
from helpers import actions, random_limits, reference_violations

import jaxsafe as js
from jaxsafe import native
from jaxsafe.kinematics import step_compensated

ROOT = pathlib.Path(__file__).resolve().parent.parent
FIELDS = ("pos_min", "pos_max", "vel_min", "vel_max", "acc_min", "acc_max", "jerk_min",
          "jerk_max")
# XLA flags that make JAX evaluate float64 expressions exactly as written.
EXACT_XLA_FLAGS = ("--xla_cpu_use_fusion_emitters=false --xla_cpu_max_isa=SSE4_2 "
                   "--xla_disable_hlo_passes=algsimp")
RTOL = 1e-12  # the equality criterion (measured: bitwise equal)
SAFETY_TOL = 1e-9  # the library's float64 guarantee, fraction of the span (test_safety.py)
# In-process JAX may contract a multiply-add into an FMA (module docstring): a few ulps,
# which near 0 exceed any relative tolerance; used only where a value can be ~0.
ULP_ATOL = 1e-15


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("native") / "ref.npz"
    env = dict(os.environ, XLA_FLAGS=EXACT_XLA_FLAGS, PYTHONPATH=str(ROOT))
    subprocess.run([sys.executable, str(ROOT / "tests" / "native_reference.py"), str(out)],
                   check=True, env=env, cwd=ROOT)
    return dict(np.load(out))


def test_c_equals_jax_float64_on_reachable_and_random_states(reference):
    ref = reference
    assert ref["pos"].size >= 100_000
    lim = js.JointLimits(**{k: ref["lim"][..., i] for i, k in enumerate(FIELDS)})
    lo, hi, status = native.safe_acceleration_range_with_status(
        lim, ref["dt"][:, None], ref["pos"], ref["vel"], ref["acc"])
    np.testing.assert_array_equal(status, ref["status"])
    np.testing.assert_allclose(lo, ref["lo"], rtol=RTOL, atol=0)
    np.testing.assert_allclose(hi, ref["hi"], rtol=RTOL, atol=0)
    # The set covers every status the states can have, not only OK: the
    # collapsed ranges (flagged, EMPTY) compare the recovery choice too
    # (measured: 7516, 5844, 7 and 94 states with status 1, 2, 3 and 4).
    assert {0, 1, 2, 4}.issubset(set(np.unique(status)))


def _c_rollout(limits, dt, pos0, acts):
    """A rollout driven by the C path (numpy; compensated state as in js.rollout)."""
    prep = native.prepare(limits, dt)
    pos, vel, acc = pos0.copy(), np.zeros_like(pos0), np.zeros_like(pos0)
    p_err, v_err = np.zeros_like(pos0), np.zeros_like(pos0)
    setpoints, statuses = [], []
    for a in acts:
        lo, hi, status = prep.range_with_status(pos, vel, acc)
        a_next = lo + 0.5 * (1.0 + np.clip(a, -1, 1)) * (hi - lo)
        pos, vel, p_err, v_err = step_compensated(pos, vel, acc, a_next, dt, p_err, v_err)
        acc = a_next
        setpoints.append(a_next)
        statuses.append(status)
    return np.array(setpoints), np.array(statuses)


_violations = jax.jit(js.trajectory_violations)


@pytest.mark.parametrize("freq", [1.0, 2.5, 4.0, 10.0, 20.0, 240.0, 1000.0])
def test_c_rollouts_are_safe_in_continuous_time(freq):
    dt, batch, steps = 1.0 / freq, 8, 250
    for seed, mode in enumerate(["random", "bang", "const"]):
        limits = js.JointLimits.iiwa7(dt) if seed != 1 else random_limits(seed, 7, dt)
        rng = np.random.default_rng(seed)
        u = rng.uniform(0, 1, (batch, 7))
        pos0 = np.asarray(limits.pos_min + u * (limits.pos_max - limits.pos_min))
        acts = np.asarray(actions(mode, seed, steps, (batch, 7),
                                  switch_prob=min(0.1, 20.0 / freq)))
        setpoints, status = _c_rollout(limits, dt, pos0, acts)
        assert (status == js.Status.OK).all(), f"{mode}: flagged states"
        own = _violations(limits, dt, pos0, 0.0, 0.0, setpoints)
        worst = reference_violations(limits, dt, pos0, 0.0, 0.0, setpoints)
        for name in own._fields:
            assert float(np.max(getattr(own, name))) <= SAFETY_TOL, f"{mode}: {name}"
            assert worst[name].max() <= SAFETY_TOL, f"{mode}: {name} (reference checker)"


def test_prepared_fast_path_equals_general_path_and_broadcasts():
    dt = 0.1
    limits = js.JointLimits.iiwa7(dt)
    prep = native.prepare(limits, dt)
    rng = np.random.default_rng(3)
    pos, vel, acc = (rng.uniform(-1, 1, (5, 7)) * s for s in (2.0, 1.5, 7.0))
    lo, hi, st = native.safe_acceleration_range_with_status(limits, dt, pos, vel, acc)
    assert lo.shape == hi.shape == st.shape == (5, 7) and st.dtype == np.int32
    for k in range(5):  # fast path: 1-D float64 contiguous of the prepared length
        lo_k, hi_k, st_k = prep.range_with_status(pos[k], vel[k], acc[k])
        np.testing.assert_array_equal(lo_k, lo[k])
        np.testing.assert_array_equal(hi_k, hi[k])
        np.testing.assert_array_equal(st_k, st[k])
    # Scalars, lists, float32, non-contiguous views and leading axes broadcast.
    lo_s, hi_s = prep.range(pos[0].tolist(), 0.0, vel[0, 0])
    assert lo_s.shape == (7,)
    lo_t, _ = prep.range(pos.T.copy().T, vel, acc)  # Fortran-ordered
    np.testing.assert_array_equal(lo_t, lo)
    lo_b, hi_b = native.safe_acceleration_range(limits, np.full((5, 1), dt), pos, vel, acc)
    np.testing.assert_array_equal(lo_b, lo)
    np.testing.assert_array_equal(hi_b, hi)
    lo_1, _ = prep.range(pos[:1], vel[:1], acc[:1])  # (1, 7) stays (1, 7)
    assert lo_1.shape == (1, 7)
    # Per-element limits broadcast against a shared state (re-prepared at full shape).
    many = js.JointLimits(**{k: np.broadcast_to(getattr(limits, k), (5, 7)) for k in FIELDS})
    lo_m, _ = native.safe_acceleration_range(many, dt, pos[0], vel[0], acc[0])
    np.testing.assert_array_equal(lo_m, np.broadcast_to(lo[0:1] * 0 + prep.range(
        pos[0], vel[0], acc[0])[0], (5, 7)))


def test_range_into_writes_the_fast_path_result_into_the_callers_arrays():
    dt = 0.05
    prep = native.prepare(js.JointLimits.iiwa7(dt), dt)
    rng = np.random.default_rng(11)
    pos, vel, acc = (rng.uniform(-1, 1, 7) * s for s in (2.0, 1.5, 7.0))
    acc[2] = np.nan  # a flagged joint travels through the status array too
    lo, hi, st = np.full(7, -1.0), np.full(7, -1.0), np.full(7, -1, np.int32)
    assert prep.range_into(pos, vel, acc, lo, hi, st) is None
    ref_lo, ref_hi, ref_st = prep.range_with_status(pos, vel, acc)
    np.testing.assert_array_equal(lo, ref_lo)
    np.testing.assert_array_equal(hi, ref_hi)
    np.testing.assert_array_equal(st, ref_st)
    assert st[2] != 0 and np.all(st[[0, 1, 3, 4, 5, 6]] == 0)
    for name, args in (("lo", (pos, vel, acc, lo[:6].copy(), hi, st)),
                       ("status", (pos, vel, acc, lo, hi, st.astype(np.int64))),
                       ("vel", (pos, vel.astype(np.float32), acc, lo, hi, st))):
        with pytest.raises(ValueError, match=name):
            prep.range_into(*args)
    with pytest.raises(ValueError, match="1-D prepared"):
        native.prepare(js.JointLimits.iiwa7(dt), np.full((2, 7), dt)).range_into(
            pos, vel, acc, lo, hi, st)


def test_apply_maps_the_action_and_steps_in_place_like_the_library():
    dt = 0.1
    prep = native.prepare(js.JointLimits.iiwa7(dt), dt)
    rng = np.random.default_rng(5)
    pos, vel = rng.uniform(-1, 1, 7), rng.uniform(-1, 1, 7)
    acc, action = rng.uniform(-5, 5, 7), rng.uniform(-1.5, 1.5, 7)  # clipped to [-1, 1]
    lo, hi = prep.range(pos, vel, acc)
    a1 = np.asarray(js.action_to_acceleration(action, lo, hi))
    p1, v1 = (np.asarray(x) for x in js.step(pos, vel, acc, a1, dt))
    prep.apply(pos, vel, acc, action, lo, hi)
    np.testing.assert_allclose(acc, a1, rtol=RTOL, atol=ULP_ATOL)
    np.testing.assert_allclose(pos, p1, rtol=RTOL, atol=ULP_ATOL)
    np.testing.assert_allclose(vel, v1, rtol=RTOL, atol=ULP_ATOL)
    with pytest.raises(ValueError, match="action"):
        prep.apply(pos, vel, acc, action.astype(np.float32), lo, hi)
    with pytest.raises(ValueError, match="pos"):
        prep.apply(pos[:3].copy(), vel, acc, action, lo, hi)


def test_nonfinite_state_gives_the_jax_fallback_and_status():
    dt = 0.05
    limits = js.JointLimits.iiwa7(dt)
    pos = np.zeros(7)
    pos[0], pos[1] = np.nan, np.inf
    acc = np.full(7, 30.0)  # outside the acceleration limits: clipped fallback
    acc[1] = np.nan
    lo, hi, st = native.safe_acceleration_range_with_status(limits, dt, pos, 0.0, acc)
    # As in jaxsafe/ranges.py: the current acceleration clipped into its limits, 0 if not finite.
    np.testing.assert_array_equal(st[:2], [js.Status.NONFINITE] * 2)
    np.testing.assert_array_equal(lo[:2], [limits.acc_max[0], 0.0])
    np.testing.assert_array_equal(hi[:2], [limits.acc_max[0], 0.0])
    # The other joints are finite states: computed normally (at rest at 0 but acc 30,
    # outside the acceleration limit: the jerk-limited correction, flagged or not).
    assert (st[2:] != js.Status.NONFINITE).all()


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda L, z: native.safe_acceleration_range({"pos": 1}, 0.1, z, z, z), "limits"),
        (lambda L, z: native.safe_acceleration_range(L, 0.0, z, z, z), "dt"),
        (lambda L, z: native.safe_acceleration_range(L, np.nan, z, z, z), "dt"),
        (lambda L, z: native.safe_acceleration_range(L, 0.1, np.zeros(6), z, z), "broadcast"),
        (lambda L, z: native.safe_acceleration_range(L, 0.1, z, np.array(["a"] * 7), z), "vel"),
        (lambda L, z: native.prepare(L, -1.0), "dt"),
        (lambda L, z: native.prepare(L, 0.1).range(z, z, np.zeros(3)), "broadcast"),
        (lambda L, z: native.prepare(L, 0.1).range(z, z, np.full(7, "x")), "acc"),
    ],
)
def test_bad_input_raises_value_error_naming_the_field(call, match):
    limits = js.JointLimits.iiwa7(0.1)
    with pytest.raises(ValueError, match=match):
        call(limits, np.zeros(7))


def test_c_prepare_rejects_invalid_limits_itself():
    # The C entry point validates too (C callers get no Python checks).
    good = [np.array([v]) for v in (-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -10.0, 10.0, 0.1)]
    native._native._prepare(*good)
    for k in range(9):
        bad = [g.copy() for g in good]
        bad[k][0] = -bad[k][0] if k < 8 else -0.1  # swap a pair's sign, or dt < 0
        with pytest.raises(ValueError, match="dt" if k == 8 else "limits"):
            native._native._prepare(*bad)


def _cc():
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    return cc


def test_example_program_compiles_runs_and_is_safe(tmp_path):
    exe = tmp_path / "trajectory"
    subprocess.run([_cc(), "-O2", "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror",
                    f"-I{ROOT / 'jaxsafe' / 'native'}", str(ROOT / "examples" / "trajectory.c"),
                    native.source_path(), "-lm", "-o", str(exe)], check=True)
    freq, steps = 10.0, 80
    out = subprocess.run([str(exe), str(freq), str(steps)], capture_output=True, text=True,
                         check=True).stdout
    rows = np.array([line.split() for line in out.splitlines()], dtype=np.float64)
    assert rows.shape == (steps * 7, 9)
    k, j, pos, vel, acc, lo, hi, action, status = rows.reshape(steps, 7, 9).transpose(2, 0, 1)
    assert (status == 0).all()
    # The same ranges from the Python binding on the printed states.
    dt = 1.0 / freq
    limits = js.JointLimits.iiwa7(dt)
    plo, phi, pst = native.safe_acceleration_range_with_status(limits, dt, pos, vel, acc)
    np.testing.assert_allclose(plo, lo, rtol=RTOL, atol=0)
    np.testing.assert_allclose(phi, hi, rtol=RTOL, atol=0)
    # Bang-bang: every setpoint is an end of its range (eq. 5 at +-1), and it is safe.
    setpoints = lo + 0.5 * (1.0 + action) * (hi - lo)
    np.testing.assert_array_equal(acc[1:], setpoints[:-1])
    viol = js.trajectory_violations(limits, dt, 0.0, 0.0, 0.0, setpoints)
    for name in viol._fields:
        assert float(np.max(getattr(viol, name))) <= SAFETY_TOL, name
    # It reaches the limits: some joint gets within 2% of a position limit.
    assert np.max(np.abs(pos) / np.asarray(limits.pos_max)) > 0.98


def test_generated_c_is_self_contained_c99(tmp_path):
    text = pathlib.Path(native.source_path()).read_text()
    assert "GENERATED FILE" in text
    for banned in ("malloc", "calloc", "free(", "printf", "<Python.h>"):
        assert banned not in text, banned
    obj = tmp_path / "jaxsafe.o"
    subprocess.run([_cc(), "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-c",
                    native.source_path(), "-o", str(obj)], check=True)
    nm = shutil.which("nm")
    if nm is not None:  # no global state: no writable data or bss symbols at all
        syms = subprocess.run([nm, str(obj)], capture_output=True, text=True, check=True).stdout
        kinds = {line.split()[-2] for line in syms.splitlines() if len(line.split()) >= 2}
        assert not kinds & set("BbDdCGgSs"), syms
        assert {"jaxsafe_range", "jaxsafe_prepare", "jaxsafe_range_n"} <= {
            line.split()[-1] for line in syms.splitlines() if " T " in line}


def test_native_imports_with_only_jax_and_numpy():
    code = ("import sys, jaxsafe.native; "
            "print(sorted(m for m in ('sympy', 'scipy', 'matplotlib', 'klimits', 'ruckig')"
            " if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"


def _clear_margin() -> float:
    text = pathlib.Path(native.source_path()).read_text()
    return float(re.search(r"#define JS_CLEAR_MARGIN (\S+)", text).group(1))


def _records(ref) -> bytes:
    """The reference states as tests/c/*_check.c read them: 12 doubles each."""
    n = ref["pos"].size
    rec = np.concatenate([ref["lim"].reshape(n, 8),
                          np.broadcast_to(ref["dt"][:, None], ref["pos"].shape).reshape(n, 1),
                          ref["pos"].reshape(n, 1), ref["vel"].reshape(n, 1),
                          ref["acc"].reshape(n, 1)], axis=1)
    return np.ascontiguousarray(rec).tobytes()


def _check_program(name: str, tmp_path) -> pathlib.Path:
    exe = tmp_path / name
    subprocess.run([_cc(), "-O2", "-std=c99", f"-I{ROOT / 'jaxsafe' / 'native'}",
                    str(ROOT / "tests" / "c" / f"{name}.c"), "-lm", "-o", str(exe)],
                   check=True)
    return exe


def test_lazy_residual_agrees_with_the_full_parts(reference, tmp_path):
    # js_residual_lazy skips the position certificates where they cannot be the
    # largest part; on a grid of setpoints over every side's [bottom, top] it
    # must give the same maximum and velocity parts as js_residual_parts, the
    # same position parts where it evaluates them, full position parts at most
    # the velocity part where it skips them (so the root finder's choice of
    # part is the same), and both shortcuts must actually be taken (else the
    # check checks nothing; on this grid the bound decides about 40% of the
    # setpoints, the return certificate skip 3.5%).
    out = subprocess.run([str(_check_program("residual_check", tmp_path))],
                         input=_records(reference), capture_output=True, check=True).stdout
    evals, mismatches, bound, ret = np.loadtxt(out.decode().splitlines()).T
    assert mismatches.sum() == 0
    assert bound.sum() > 0.1 * evals.sum() and ret.sum() > 0.01 * evals.sum()


def test_quick_top_test_only_passes_clearly_accepted_tops(reference, tmp_path):
    # js_top_is_clear returns a side's top before any residual is evaluated;
    # its bounds must hold on every state, most of all at the edge of the
    # region it accepts (tests/c/top_clear_check.c finds that edge).
    out = subprocess.run([str(_check_program("top_clear_check", tmp_path))],
                         input=_records(reference), capture_output=True, check=True).stdout
    ref = reference
    clear, r_top, r_edge = np.loadtxt(out.decode().splitlines()).T
    clear = clear.astype(bool)
    margin = _clear_margin()
    # Sound: a top it passes is accepted with (nearly) the full margin to spare.
    assert np.all(r_top[clear] <= -0.5 * margin)
    edge = np.isfinite(r_edge)
    assert edge.sum() > 0.5 * edge.size
    assert np.all(r_edge[edge] <= -0.5 * margin)
    # Useful: at 240 Hz it decides most sides (the point of it, benchmarks/latency.py).
    fast = np.repeat(np.broadcast_to(ref["dt"][:, None], ref["pos"].shape).reshape(-1), 2)
    assert clear[np.isclose(fast, 1.0 / 240.0)].mean() > 0.5
