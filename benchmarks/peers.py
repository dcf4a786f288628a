"""Adapters around third-party peers, used only by the benchmarks.

Nothing in the ``jaxsafe`` package imports this module. It wraps the public
APIs of two installed libraries so that benchmarks can compare against them:

* ``klimits`` (Kiemel & Kroeger, the authors' reference implementation of the
  safe-acceleration-range method, PyPI 1.1.3): :func:`klimits_range`,
  :func:`klimits_rollout`, :func:`klimits_time_per_call`;
* ``ruckig`` (jerk-limited online trajectory generation, PyPI 0.19.4):
  :func:`ruckig_time_per_call`, :func:`ruckig_step_toward`.

All quantities are absolute SI units (rad, rad/s, rad/s^2, rad/s^3). Limits are
those of the KUKA LBR iiwa 7 used in the paper; the jerk limit is
``jerk_factor * (acc_max - acc_min) * freq_hz``, i.e. with ``jerk_factor=1`` the
acceleration can swing over its whole range in one decision step.

Notes on klimits (``klimits.PosVelJerkLimitation``, a Cython class):

* it takes absolute pos/vel/acc; by default (``normalize_acc_range=True``) it
  *returns* the range normalised to [-1, 1] of the acceleration limits and
  with shape (2, n); the adapter passes ``normalize_acc_range=False`` and gets
  absolute rad/s^2 with shape (n, 2);
* its arguments must be writable float64 numpy arrays (lists, float32 and
  read-only buffers such as ``np.asarray(jax_array)`` raise), and their length
  is not checked (shorter arrays are read out of bounds), so the adapter
  copies and checks them;
* it does not raise on bad states: it returns a per-joint violation code
  (0 ok, 1/2 inconsistent limits, 4 range outside the acceleration limits,
  5 velocity outside its limits, 6 position outside its limits), kept by the
  adapter in ``.last_code``; NaN input gives a NaN-free range and code 0;
* an instance holds scratch buffers written on every call, so one instance
  must not be called from two threads at once; ``num_threads=None`` would make
  it loop over the joints with OpenMP, the adapter uses 1 (serial).

Notes on ruckig: the community version accepts ``min_position`` /
``max_position`` but does not enforce them (it plans through the limits and
still reports ``Working``), so they are left unset here; it plans a whole
time-optimal trajectory to a target rather than a range of safe setpoints.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = [
    "IIWA_ACC_MAX",
    "IIWA_POS_MAX",
    "IIWA_VEL_MAX",
    "KlimitsRange",
    "iiwa_limits",
    "klimits_range",
    "klimits_rollout",
    "klimits_time_per_call",
    "ruckig_step_toward",
    "ruckig_time_per_call",
]

# KUKA LBR iiwa 7 limits (symmetric), as used by Kiemel & Kroeger.
IIWA_POS_MAX = np.array(
    [
        2.96705972839,
        2.09439510239,
        2.96705972839,
        2.09439510239,
        2.96705972839,
        2.09439510239,
        3.05432619099,
    ]
)
IIWA_VEL_MAX = np.array(
    [
        1.71042266695,
        1.71042266695,
        1.74532925199,
        2.26892802759,
        2.44346095279,
        3.14159265359,
        3.14159265359,
    ]
)
IIWA_ACC_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])


def iiwa_limits(freq_hz: float, n_joints: int = 7, jerk_factor: float = 1.0) -> dict:
    """iiwa limits of the first ``n_joints`` joints as (n, 2) [min, max] arrays."""
    if not 1 <= n_joints <= 7:
        raise ValueError(f"n_joints must be in 1..7, got {n_joints}")
    if freq_hz <= 0:
        raise ValueError(f"freq_hz must be positive, got {freq_hz}")
    p = IIWA_POS_MAX[:n_joints]
    v = IIWA_VEL_MAX[:n_joints]
    a = IIWA_ACC_MAX[:n_joints]
    j = jerk_factor * (a - (-a)) * freq_hz

    def sym(x):
        return np.ascontiguousarray(np.stack([-x, x], axis=1), dtype=np.float64)

    return {"pos": sym(p), "vel": sym(v), "acc": sym(a), "jerk": sym(j)}


# --------------------------------------------------------------------------- klimits


class KlimitsRange:
    """``f(pos, vel, acc) -> (acc_lo, acc_hi)`` from ``klimits.PosVelJerkLimitation``.

    Position, velocity and jerk limitation are all on (klimits' defaults, set
    explicitly). ``last_code`` holds the per-joint violation codes of the last
    call (float array, 0 = ok). ``limiter`` is the klimits object.
    """

    def __init__(
        self,
        freq_hz: float,
        n_joints: int = 7,
        jerk_factor: float = 1.0,
        num_threads: int | None = 1,
    ):
        from klimits import PosVelJerkLimitation

        self.freq_hz = float(freq_hz)
        self.dt = 1.0 / self.freq_hz
        self.n_joints = int(n_joints)
        self.limits = iiwa_limits(freq_hz, n_joints, jerk_factor)
        self.limiter = PosVelJerkLimitation(
            time_step=self.dt,
            pos_limits=self.limits["pos"],
            vel_limits=self.limits["vel"],
            acc_limits=self.limits["acc"],
            jerk_limits=self.limits["jerk"],
            acceleration_after_max_vel_limit_factor=0.0001,  # klimits' default
            set_velocity_after_max_pos_to_zero=True,
            limit_velocity=True,
            limit_position=True,
            soft_velocity_limits=False,
            soft_position_limits=False,
            normalize_acc_range=False,  # absolute rad/s^2, shape (n, 2)
            num_threads=num_threads,
        )
        self.last_code = np.zeros(self.n_joints)

    def _arg(self, x, name):
        a = np.array(x, dtype=np.float64, copy=True)  # writable, contiguous, owned
        if a.shape != (self.n_joints,):
            raise ValueError(
                f"{name} must have shape ({self.n_joints},), got {a.shape}"
            )
        return a

    def range_array(self, pos, vel, acc) -> np.ndarray:
        """The range as one (n, 2) array [lo, hi]."""
        rng, code = self.limiter.calculate_valid_acceleration_range(
            self._arg(pos, "pos"), self._arg(vel, "vel"), self._arg(acc, "acc")
        )
        self.last_code = code
        return rng

    def __call__(self, pos, vel, acc):
        rng = self.range_array(pos, vel, acc)
        return rng[:, 0].copy(), rng[:, 1].copy()


def klimits_range(
    freq_hz: float,
    n_joints: int = 7,
    jerk_factor: float = 1.0,
    num_threads: int | None = 1,
) -> KlimitsRange:
    """klimits' safe acceleration range for the iiwa at ``freq_hz`` decision steps."""
    return KlimitsRange(freq_hz, n_joints, jerk_factor, num_threads)


def klimits_rollout(
    freq_hz: float,
    actions,
    pos0=None,
    vel0=None,
    acc0=None,
    jerk_factor: float = 1.0,
    return_codes: bool = False,
):
    """Roll out ``actions`` (steps, n) in [-1, 1] through klimits' safe range.

    Each step: ``(lo, hi) = range(p0, v0, a0)``, ``a1 = lo + (1 + m)/2 (hi - lo)``,
    ``v1 = v0 + dt (a0 + a1)/2``, ``p1 = p0 + v0 dt + dt^2 (2 a0 + a1)/6``.
    Returns ``pos, vel, acc`` of shape (steps + 1, n) and ``ranges`` of shape
    (steps, n, 2); with ``return_codes`` also klimits' violation codes (steps, n).
    The start state defaults to rest at zero.
    """
    actions = np.asarray(actions, dtype=np.float64)
    if actions.ndim != 2:
        raise ValueError(
            f"actions must have shape (steps, n_joints), got {actions.shape}"
        )
    if np.any(np.abs(actions) > 1.0):
        raise ValueError("actions must lie in [-1, 1]")
    steps, n = actions.shape
    f = klimits_range(freq_hz, n, jerk_factor)
    dt = f.dt
    pos = np.zeros((steps + 1, n))
    vel = np.zeros((steps + 1, n))
    acc = np.zeros((steps + 1, n))
    ranges = np.zeros((steps, n, 2))
    codes = np.zeros((steps, n))
    for x, x0 in ((pos, pos0), (vel, vel0), (acc, acc0)):
        if x0 is not None:
            x[0] = x0
    for k in range(steps):
        p0, v0, a0 = pos[k], vel[k], acc[k]
        rng = f.range_array(p0, v0, a0)
        ranges[k] = rng
        codes[k] = f.last_code
        lo, hi = rng[:, 0], rng[:, 1]
        a1 = lo + 0.5 * (1.0 + actions[k]) * (hi - lo)
        acc[k + 1] = a1
        vel[k + 1] = v0 + dt * 0.5 * (a0 + a1)
        pos[k + 1] = p0 + v0 * dt + dt * dt * (2.0 * a0 + a1) / 6.0
    if return_codes:
        return pos, vel, acc, ranges, codes
    return pos, vel, acc, ranges


def klimits_time_per_call(
    freq_hz: float = 4.0,
    n_calls: int = 20000,
    seed: int = 0,
    raw: bool = False,
    num_threads: int | None = 1,
) -> float:
    """Median seconds per 7-joint klimits call on states of a random-action rollout.

    ``raw=True`` times ``PosVelJerkLimitation.calculate_valid_acceleration_range``
    alone on prepared float64 arrays; otherwise the adapter call (argument
    copies and checks included).
    """
    rng = np.random.default_rng(seed)
    pos, vel, acc, _ = klimits_rollout(freq_hz, rng.uniform(-1, 1, (n_calls, 7)))
    f = klimits_range(freq_hz, 7, num_threads=num_threads)
    call = f.limiter.calculate_valid_acceleration_range if raw else f
    states = [
        (np.array(pos[k]), np.array(vel[k]), np.array(acc[k])) for k in range(n_calls)
    ]
    for s in states[:200]:  # warm-up
        call(*s)
    times = np.empty(n_calls)
    clock = time.perf_counter
    for k, s in enumerate(states):
        t0 = clock()
        call(*s)
        times[k] = clock() - t0
    return float(np.median(times))


# --------------------------------------------------------------------------- ruckig


def _ruckig_input(freq_hz: float, n_joints: int, jerk_factor: float):
    import ruckig

    lim = iiwa_limits(freq_hz, n_joints, jerk_factor)
    inp = ruckig.InputParameter(n_joints)
    inp.max_velocity = lim["vel"][:, 1]
    inp.max_acceleration = lim["acc"][:, 1]
    inp.max_jerk = lim["jerk"][:, 1]
    # min_* default to -max_*; position limits are not enforced by community
    # Ruckig, so they are not set.
    return inp


def ruckig_time_per_call(
    n_calls: int,
    freq_hz: float = 4.0,
    jerk_factor: float = 1.0,
    seed: int = 0,
    method: str = "calculate",
) -> float:
    """Median seconds per 7-DoF Ruckig computation (a fresh plan every call).

    States come from a klimits random-action rollout at ``freq_hz`` (so they
    are within the limits); targets are uniform in 90% of the position range
    with zero velocity and acceleration. ``method="calculate"`` times the
    offline ``Ruckig(7).calculate(inp, trajectory)``; ``method="update"`` times
    ``Ruckig(7, dt).update(inp, out)`` (the input changes every call, so each
    call recalculates). Setting the inputs is not timed.
    """
    import ruckig

    n = 7
    rng = np.random.default_rng(seed)
    pos, vel, acc, _ = klimits_rollout(freq_hz, rng.uniform(-1, 1, (n_calls, n)))
    targets = rng.uniform(-0.9, 0.9, (n_calls, n)) * IIWA_POS_MAX
    inp = _ruckig_input(freq_hz, n, jerk_factor)
    if method == "calculate":
        otg = ruckig.Ruckig(n)
        res_obj = ruckig.Trajectory(n)
        call = otg.calculate
    elif method == "update":
        otg = ruckig.Ruckig(n, 1.0 / freq_hz)
        res_obj = ruckig.OutputParameter(n)
        call = otg.update
    else:
        raise ValueError(f"method must be 'calculate' or 'update', got {method!r}")
    ok = (ruckig.Result.Working, ruckig.Result.Finished)
    times = np.empty(n_calls)
    clock = time.perf_counter
    bad = 0
    for k in range(-min(200, n_calls), n_calls):  # negative k: warm-up
        i = k % n_calls
        inp.current_position = pos[i]
        inp.current_velocity = vel[i]
        inp.current_acceleration = acc[i]
        inp.target_position = targets[i]
        t0 = clock()
        res = call(inp, res_obj)
        t1 = clock()
        if k >= 0:
            times[k] = t1 - t0
            bad += res not in ok
    if bad:
        raise RuntimeError(f"ruckig failed on {bad} of {n_calls} states")
    return float(np.median(times))


def ruckig_step_toward(
    freq_hz: float, pos, vel, acc, target_pos, jerk_factor: float = 1.0
) -> np.ndarray:
    """Acceleration Ruckig commands one decision step (``1/freq_hz``) ahead.

    Plans the time-optimal, time-synchronised, jerk-limited trajectory from
    ``(pos, vel, acc)`` to ``target_pos`` at rest with the iiwa velocity,
    acceleration and jerk limits and returns its acceleration at ``t = dt``
    (``OutputParameter.new_acceleration`` of one ``update``). Within the step
    Ruckig's acceleration is piecewise linear, not a single linear ramp.
    """
    import ruckig

    pos = np.asarray(pos, dtype=np.float64)
    n = pos.shape[0]
    otg = ruckig.Ruckig(n, 1.0 / freq_hz)
    inp = _ruckig_input(freq_hz, n, jerk_factor)
    out = ruckig.OutputParameter(n)
    inp.current_position = pos
    inp.current_velocity = np.asarray(vel, dtype=np.float64)
    inp.current_acceleration = np.asarray(acc, dtype=np.float64)
    inp.target_position = np.asarray(target_pos, dtype=np.float64)
    inp.target_velocity = np.zeros(n)
    inp.target_acceleration = np.zeros(n)
    res = otg.update(inp, out)  # raises ruckig.RuckigError on invalid input
    if res not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise RuntimeError(f"ruckig update returned {res}")
    return np.array(out.new_acceleration)


# --------------------------------------------------------------------------- checks


def _continuous_extrema(pos, vel, acc, dt, n_sub=64):
    """Max |pos|, |vel| over each step of a rollout, sampled ``n_sub`` times per step."""
    s = np.linspace(0.0, 1.0, n_sub + 1)[None, :, None] * dt
    p0, v0, a0, a1 = pos[:-1, None], vel[:-1, None], acc[:-1, None], acc[1:, None]
    jerk = (a1 - a0) / dt
    p = p0 + v0 * s + a0 * s**2 / 2 + jerk * s**3 / 6
    v = v0 + a0 * s + jerk * s**2 / 2
    return np.abs(p).max(axis=(0, 1)), np.abs(v).max(axis=(0, 1))


if __name__ == "__main__":
    import klimits
    import ruckig

    print(
        f"klimits {klimits.__version__}, ruckig {getattr(ruckig, '__version__', '?')}"
    )

    # 1. Published check: from rest at p = 0, 4 Hz, joint 1 -> about +-6.84 rad/s^2.
    f4 = klimits_range(4.0)
    lo, hi = f4(np.zeros(7), np.zeros(7), np.zeros(7))
    print("1. klimits range from rest at 4 Hz, all joints [rad/s^2]:")
    print("   lo", np.round(lo, 4))
    print("   hi", np.round(hi, 4))
    print(f"   joint 1: [{lo[0]:.4f}, {hi[0]:.4f}]  (published: about +-6.84)")

    # 2. Rollout with random actions.
    steps = 20000
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 7))
    pos, vel, acc, ranges, codes = klimits_rollout(4.0, actions, return_codes=True)
    pmax, vmax = _continuous_extrema(pos, vel, acc, 0.25)
    jerk = np.abs(np.diff(acc, axis=0)).max(axis=0) * 4.0
    print(
        f"2. rollout, 4 Hz, {steps} random steps: nonzero codes {int(np.count_nonzero(codes))}"
    )
    print(
        "   max |p|/p_max (at steps)  ", np.round(np.abs(pos).max(0) / IIWA_POS_MAX, 4)
    )
    print(
        "   max |p|/p_max (continuous)",
        np.round(pmax / IIWA_POS_MAX, 4),
        f"(worst overshoot {np.max(pmax - IIWA_POS_MAX):.2e} rad)",
    )
    print("   max |v|/v_max (continuous)", np.round(vmax / IIWA_VEL_MAX, 4))
    print(
        "   max |a|/a_max             ", np.round(np.abs(acc).max(0) / IIWA_ACC_MAX, 4)
    )
    print("   max |j|/j_max             ", np.round(jerk / (2 * IIWA_ACC_MAX * 4.0), 4))

    # 3./4. Timings (median seconds per 7-joint call).
    t_adapter = klimits_time_per_call(4.0, 20000)
    t_raw = klimits_time_per_call(4.0, 20000, raw=True)
    # OpenMP over 7 joints is slow on small machines; few calls suffice.
    t_omp = klimits_time_per_call(4.0, 300, raw=True, num_threads=None)
    print("3. klimits median per 7-joint call at 4 Hz over 20000 rollout states:")
    print(
        f"   raw calculate_valid_acceleration_range, num_threads=1:    {t_raw * 1e6:7.2f} us"
    )
    print(
        f"   raw, num_threads=None (OpenMP, {klimits.get_num_threads()} threads, 300 calls): "
        f"{t_omp * 1e6:7.2f} us"
    )
    print(
        f"   adapter f(pos, vel, acc) (copies + checks):           {t_adapter * 1e6:7.2f} us"
    )
    t_calc = ruckig_time_per_call(20000, 4.0, method="calculate")
    t_upd = ruckig_time_per_call(20000, 4.0, method="update")
    print("4. ruckig median per 7-DoF plan (same states, random targets):")
    print(f"   Ruckig(7).calculate(inp, traj):     {t_calc * 1e6:7.2f} us")
    print(f"   Ruckig(7, 0.25).update(inp, out):   {t_upd * 1e6:7.2f} us")
    a_next = ruckig_step_toward(
        4.0, np.zeros(7), np.zeros(7), np.zeros(7), np.full(7, 1.0)
    )
    print("   ruckig_step_toward(4 Hz, rest at 0 -> 1 rad):", np.round(a_next, 4))
