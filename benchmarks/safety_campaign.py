"""Safety at scale: many robots, random limits, every interval checked exactly.

``python benchmarks/safety_campaign.py --joint-steps 1e7 [--dtype float64] [--start moving]``
``python benchmarks/safety_campaign.py --replay SEED:ROBOT``
``python benchmarks/safety_campaign.py --dtype float32 --device-actions ...`` (accelerators)

Each chunk draws ``--robots`` robots of 7 joints from a seed: asymmetric
random limits (scale of the iiwa, see ``draw_chunk``), a prediction frequency
log-uniform in [1, 1000] Hz (``--freqs``), a jerk factor in [0.2, 1.0], a start at rest at a
random position inside the limits, and an action mode (random, bang-bang with
random switching, or constant). ``--limits shared`` draws one limit set,
frequency and jerk factor per chunk for all its robots instead (arrays of one
row): the range then sees limits constant over the batch and, where a chunk
has at least ``COMPACT_MIN_ELEMENTS`` joints, lays its operands out
joint-major on XLA:CPU (``jaxsafe.ranges._use_joint_major``), as a caller with one
robot model does; per-robot limits keep the flat layout. ``--start moving``
gives every joint a random velocity and acceleration as well
(:func:`draw_start`), kept where the range's status there is OK (the other
joints start at rest). The guarantee
promises nothing there, since such states need not be reachable from rest;
the campaign measures how the range degrades. A ``lax.scan`` rolls all of
them through ``safe_acceleration_range`` and, in the same jitted computation, checks every
interval exactly in continuous time (extrema of the quadratic velocity and the
cubic position, in float64 even for float32 rollouts), counting empty ranges,
non-finite outputs and flagged states. Prints a table and writes
``benchmarks/results/safety_campaign_<dtype>_<machine>.json`` and ``.md``
with the ten worst cases, each replayable by ``--replay SEED:ROBOT``.
``--range chatter`` rolls the robots through
``jaxsafe.chatter_acceleration_range`` instead (float64 only; results named
``..._chatter``); ``--range tight`` through ``jaxsafe.tight_acceleration_range``
(float64 only; each robot's dt is traced, so both ranges run and each robot
takes the one its dt selects).
"""

from __future__ import annotations

import argparse
import functools
import json
import pathlib
import time
from typing import NamedTuple

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from throughput import machine  # noqa: E402

import jaxsafe as js  # noqa: E402
from jaxsafe.kinematics import interval_extrema, step_compensated  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
N_JOINTS = 7
MODES = ("random", "bang", "const")
# Prediction frequencies (Hz), log-uniform between these; `--freqs` narrows them
# (e.g. to the long steps, 1 to 5 Hz, where the rebound floors bind).
FREQS = (1.0, 1000.0)
FIELDS = ("pos", "vel", "acc", "jerk")
# Flagged robot-joints listed (with their states) in the results, the first
# by chunk and robot: enough to replay and diagnose each kind, few enough to
# keep the file small.
MAX_FLAGGED_LISTED = 50
# The continuous-time guarantee, as a fraction of the span: a joint
# whose worst excess passes it counts as violating.
GUARANTEE = {np.dtype(np.float64): 1e-9, np.dtype(np.float32): 1e-4}


def _draw_robots(rng, robots: int, shared: bool = False, freqs: tuple = FREQS):
    """Per-robot draws: limits, dt, start positions, action modes and frequencies.

    ``shared``: one draw of the limits, dt and jerk factor for all robots,
    arrays of one row (``(1, 7)``, dt ``(1, 1)``) that broadcast; the start
    positions and modes stay per robot. ``info`` is per robot either way.
    ``freqs``: the frequency range (Hz, log-uniform)."""
    rows = 1 if shared else robots
    shape = (rows, N_JOINTS)
    u = lambda lo, hi, s=shape: rng.uniform(lo, hi, s)
    pmax, vmax, amax = u(1.0, 3.0), u(1.0, 3.5), u(5.0, 25.0)
    pmin, vmin, amin = -pmax * u(0.6, 1.4), -vmax * u(0.6, 1.4), -amax * u(0.6, 1.4)
    freq = np.exp(u(np.log(freqs[0]), np.log(freqs[1]), (rows, 1)))
    dt = 1.0 / freq
    jerk_factor = u(0.2, 1.0)
    jmax = jerk_factor * (amax - amin) / dt
    jmin = -jmax * u(0.7, 1.0)
    limits = js.JointLimits(pos_min=pmin, pos_max=pmax, vel_min=vmin, vel_max=vmax,
                            acc_min=amin, acc_max=amax, jerk_min=jmin, jerk_max=jmax)
    pos0 = pmin + u(0.0, 1.0, (robots, N_JOINTS)) * (pmax - pmin)
    mode = rng.integers(0, len(MODES), (robots, 1))
    info = {"freq": np.broadcast_to(freq[:, 0], (robots,)),
            "jerk_factor": np.broadcast_to(jerk_factor, (robots, N_JOINTS)), "mode": mode[:, 0]}
    return limits, dt, pos0, mode, freq, info


def _rows(x, robots: int, robot):
    """The rows ``robot`` (a slice or an index array) of ``x``, per robot
    ``(robots, ...)``; a shared row (``--limits shared``) stays as it is."""
    return x[robot] if np.shape(x)[0] == robots else x


def _switch_probability(freq):
    """Bang-bang switching probability per step: 20 switches/s, at most 0.2 per step."""
    return np.minimum(0.2, 20.0 / freq)


def draw_chunk(seed: int, robots: int, steps: int, dtype, select=None, shared: bool = False,
               freqs: tuple = FREQS):
    """Limits, dt, start positions and actions of one chunk (deterministic in seed).

    The actions, ``(steps, robots, 7)``, are drawn here on the host (numpy).
    ``select`` (an index array): only those robots, with the draws they have
    in the whole chunk (every random number is still drawn, in the same
    order; the arithmetic on them is done for the selected robots only);
    ``info`` still describes every robot of the chunk. ``shared``: one limit
    set and dt for all robots (:func:`_draw_robots`); ``freqs`` its frequency range.
    """
    rng = np.random.default_rng(seed)
    limits, dt, pos0, mode, freq, info = _draw_robots(rng, robots, shared, freqs)
    shape = (robots, N_JOINTS)
    robot = slice(None) if select is None else select  # a slice copies nothing
    keep = functools.partial(_rows, robots=robots, robot=robot)

    rand = rng.uniform(-1.0, 1.0, (steps, *shape))[:, robot]
    switch = rng.uniform(0.0, 1.0, (steps, *shape))[:, robot] < keep(_switch_probability(freq))
    const = keep(rng.uniform(-1.0, 1.0, shape))
    limits, dt, pos0, mode = (jax.tree_util.tree_map(keep, limits), keep(dt), keep(pos0),
                              keep(mode))
    bang = np.cumprod(np.where(switch, -1.0, 1.0), axis=0)
    acts = np.where(mode == 0, rand, np.where(mode == 1, bang, const))
    return limits.astype(dtype), dt.astype(dtype), pos0.astype(dtype), acts.astype(dtype), info


# --start moving: the start acceleration is a uniform draw inside the limits
# times a per-robot factor u^2 (u uniform in [0, 1]), so that small and large
# accelerations both occur; at 1 Hz a uniform draw alone is mostly flagged.
START_ACC_POWER = 2.0


def draw_start(seed: int, limits, dt, pos0, robots: int, select=None):
    """Random start velocities and accelerations, ``(vel0, acc0)`` like ``pos0``.

    Drawn from their own stream (``seed`` with a second key), so the chunk's
    other draws are unchanged; ``select`` as in :func:`draw_chunk` (``limits``,
    ``dt``, ``pos0`` are already the selected robots'). Velocities are uniform
    inside the limits; accelerations see ``START_ACC_POWER``. Where the range's
    status at the start is not OK, that joint starts at rest instead.
    """
    rng = np.random.default_rng([seed, 1])
    shape = (robots, N_JOINTS)
    robot = slice(None) if select is None else select
    u_v = rng.uniform(-1.0, 1.0, shape)[robot]
    u_a = (rng.uniform(-1.0, 1.0, shape)
           * rng.uniform(0.0, 1.0, (robots, 1)) ** START_ACC_POWER)[robot]
    inside = lambda u, lo, hi: np.where(u > 0, u * hi, -u * lo)  # noqa: E731
    vel0 = inside(u_v, np.asarray(limits.vel_min), np.asarray(limits.vel_max))
    acc0 = inside(u_a, np.asarray(limits.acc_min), np.asarray(limits.acc_max))
    vel0, acc0 = vel0.astype(pos0.dtype), acc0.astype(pos0.dtype)
    status = np.asarray(js.safe_acceleration_range_with_status(limits, dt, pos0, vel0, acc0)[2])
    ok = status == js.Status.OK
    return np.where(ok, vel0, 0.0).astype(pos0.dtype), np.where(ok, acc0, 0.0).astype(pos0.dtype)


class DeviceActions(NamedTuple):
    """What :func:`run_chunk_device` draws each step's actions from, on the device."""

    keys: jax.Array  # (robots,) jax.random keys, one per robot
    mode: jax.Array  # (robots, 1) int: index into MODES
    const: jax.Array  # (robots, 7) the constant mode's actions
    switch_p: jax.Array  # (robots, 1) bang-bang switching probability per step


def draw_chunk_device(seed: int, robots: int, dtype, shared: bool = False,
                      freqs: tuple = FREQS):
    """Like :func:`draw_chunk`, but the per-step actions are drawn on the device
    inside the scan (``jax.random``, keyed by seed, robot and step), so that no
    ``(steps, robots, 7)`` array is drawn on the host or copied (3.7 GB for
    65536 robots x 2000 steps in float32). Same per-robot draws."""
    rng = np.random.default_rng(seed)
    limits, dt, pos0, mode, freq, info = _draw_robots(rng, robots, shared, freqs)
    const = rng.uniform(-1.0, 1.0, (robots, N_JOINTS))
    keys = jax.random.split(jax.random.key(seed), robots)
    switch_p = np.broadcast_to(_switch_probability(freq), (robots, 1))
    gen = DeviceActions(keys, jnp.asarray(mode, jnp.int32),
                        jnp.asarray(const, dtype), jnp.asarray(switch_p, dtype))
    return limits.astype(dtype), dt.astype(dtype), pos0.astype(dtype), gen, info


def _excess(lo, hi, vmin, vmax):
    """Signed excess over the limits, as a fraction of the span: > 0 is a
    violation; <= 0 is none, and then says how close the motion came."""
    return jnp.maximum(hi - vmax, vmin - lo) / (vmax - vmin)


def _float64(limits, dt):
    """The checks' float64 copies of the limits and dt (made once per chunk)."""
    return jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), limits), dt.astype(jnp.float64)


# --range: which range the robots follow (both take and return the same).
RANGES = {"base": js.safe_acceleration_range_with_status,
          "chatter": js.chatter_acceleration_range_with_status,
          "tight": js.tight_acceleration_range_with_status}
FLOAT64_ONLY = ("chatter", "tight")


def _check_step(limits, dt, lim64, dt64, carry, action, which: str = "base"):
    """One decision step of every robot: range (``RANGES[which]``), setpoint,
    exact checks."""
    ((p, v, a, p_err, v_err), (p64, v64, a64, p64_lo, v64_lo), worst, worst_local, counts,
     flags) = carry
    lo, hi, status = RANGES[which](limits, dt, p, v, a)
    flags = _record_flags(flags, status, (p, v, a))
    a_next = js.action_to_acceleration(action, lo, hi)
    p1, v1, p_err, v_err = step_compensated(p, v, a, a_next, dt, p_err, v_err)
    # Exact check of the setpoint trajectory, integrated in float64.
    an64 = a_next.astype(jnp.float64)
    ext = interval_extrema(p64, v64, a64, an64, dt64)
    jerk = (an64 - a64) / dt64
    new = jnp.stack([
        _excess(ext.pos_min, ext.pos_max, lim64.pos_min, lim64.pos_max),
        _excess(ext.vel_min, ext.vel_max, lim64.vel_min, lim64.vel_max),
        _excess(an64, an64, lim64.acc_min, lim64.acc_max),
        _excess(jerk, jerk, lim64.jerk_min, lim64.jerk_max),
    ])
    # The range's own guarantee: the interval from the stored state.
    ext_s = interval_extrema(p.astype(jnp.float64), v.astype(jnp.float64), a64, an64, dt64)
    local = jnp.stack([
        _excess(ext_s.pos_min, ext_s.pos_max, lim64.pos_min, lim64.pos_max),
        _excess(ext_s.vel_min, ext_s.vel_max, lim64.vel_min, lim64.vel_max),
    ])
    # The reference itself as a double word in float64 (~1e-30 relative).
    p64n, v64n, p64_lo, v64_lo = step_compensated(p64, v64, a64, an64, dt64, p64_lo, v64_lo)
    counts = counts + jnp.stack([
        (lo > hi).sum(), (~jnp.isfinite(lo) | ~jnp.isfinite(hi)).sum(), (status != 0).sum(),
    ])
    return ((p1, v1, a_next, p_err, v_err), (p64n, v64n, an64, p64_lo, v64_lo),
            jnp.maximum(worst, new), jnp.maximum(worst_local, local), counts, flags)


class Flags(NamedTuple):
    """Where each robot-joint was first flagged (status not OK): ``step`` (-1:
    never), ``status``, the state then (``at``: pos, vel, acc) and the state
    one decision step before (``before``; the start where flagged at step 0),
    whose chosen setpoint led there; ``t`` counts the steps and ``last`` holds
    the previous step's state."""
    t: jax.Array
    step: jax.Array
    status: jax.Array
    before: jax.Array  # (3, robots, 7)
    at: jax.Array  # (3, robots, 7)
    last: jax.Array  # (3, robots, 7)


def _record_flags(flags: Flags, status, state) -> Flags:
    state = jnp.stack(state)
    new = (status != 0) & (flags.step < 0)
    return Flags(flags.t + 1, jnp.where(new, flags.t, flags.step),
                 jnp.where(new, status, flags.status),
                 jnp.where(new, flags.last, flags.before), jnp.where(new, state, flags.at), state)


def _initial_carry(pos0, vel0=None, acc0=None):
    z = jnp.zeros_like(pos0)
    vel0 = z if vel0 is None else vel0
    acc0 = z if acc0 is None else acc0
    z64 = z.astype(jnp.float64)
    f64 = lambda x: x.astype(jnp.float64)  # noqa: E731
    start = jnp.stack([pos0, vel0, acc0])
    flags = Flags(jnp.zeros((), jnp.int32), jnp.full(pos0.shape, -1, jnp.int32),
                  jnp.zeros(pos0.shape, jnp.int32), start, start, start)
    return ((pos0, vel0, acc0, z, z), (f64(pos0), f64(vel0), f64(acc0), z64, z64),
            jnp.full((4, *pos0.shape), -jnp.inf), jnp.full((2, *pos0.shape), -jnp.inf),
            jnp.zeros(3, jnp.int64), flags)


def _summary(carry):
    _, _, worst, worst_local, counts, flags = carry
    return worst, worst_local.reshape(2, -1).max(1), counts, flags._replace(last=None)


@functools.partial(jax.jit, static_argnames="which")
def run_chunk(limits, dt, pos0, acts, vel0=None, acc0=None, which: str = "base"):
    """Roll out and check; per robot-joint worst violations and counts.
    Starts at rest at ``pos0`` unless ``vel0``, ``acc0`` are given."""
    lim64, dt64 = _float64(limits, dt)
    carry, _ = jax.lax.scan(lambda c, act: (_check_step(limits, dt, lim64, dt64, c, act, which),
                                            None),
                            _initial_carry(pos0, vel0, acc0), acts)
    return _summary(carry)


@functools.partial(jax.jit, static_argnames=("steps", "which"))
def run_chunk_device(limits, dt, pos0, gen: DeviceActions, steps: int, vel0=None, acc0=None,
                     which: str = "base"):
    """:func:`run_chunk` with the actions drawn on the device, step by step."""

    def draw(key, t):  # one robot's 7 uniform and 7 switching draws at step t
        return jax.random.uniform(jax.random.fold_in(key, t), (2, N_JOINTS), pos0.dtype)

    def body(c, t):
        carry, bang = c
        u = jax.vmap(draw, (0, None))(gen.keys, t)  # (robots, 2, 7)
        rand = 2.0 * u[:, 0] - 1.0
        bang = jnp.where(u[:, 1] < gen.switch_p, -bang, bang)
        action = jnp.where(gen.mode == 0, rand, jnp.where(gen.mode == 1, bang, gen.const))
        return (_check_step(limits, dt, lim64, dt64, carry, action, which), bang), None

    lim64, dt64 = _float64(limits, dt)

    (carry, _), _ = jax.lax.scan(body, (_initial_carry(pos0, vel0, acc0), jnp.ones_like(pos0)),
                                 jnp.arange(steps))
    return _summary(carry)


def _run(seed: int, robots: int, steps: int, dtype, device_actions: bool, select=None,
         start: str = "rest", shared: bool = False, freqs: tuple = FREQS, which: str = "base"):
    """Draw chunk ``seed`` and check it (robots following ``RANGES[which]``);
    ``select`` (an index array) keeps only those robots, with the actions they
    had in the whole chunk (replay).
    ``info["moving"]``: how many joints start moving (``start="moving"``);
    ``shared``: one limit set and dt for the chunk (:func:`_draw_robots`)."""
    sel = (lambda tree: tree) if select is None else (lambda tree: jax.tree_util.tree_map(
        functools.partial(_rows, robots=robots, robot=select), tree))
    if device_actions:
        limits, dt, pos0, gen, info = draw_chunk_device(seed, robots, dtype, shared, freqs)
        limits, dt, pos0, gen = sel((limits, dt, pos0, gen))
    else:
        limits, dt, pos0, acts, info = draw_chunk(seed, robots, steps, dtype, select, shared, freqs)
    vel0 = acc0 = None
    if start == "moving":
        vel0, acc0 = draw_start(seed, limits, dt, pos0, robots, select)
        info["moving"] = int(((vel0 != 0) | (acc0 != 0)).sum())
    if device_actions:
        return run_chunk_device(limits, dt, pos0, gen, steps, vel0, acc0, which=which), info
    return run_chunk(limits, dt, pos0, jnp.asarray(acts), vel0, acc0, which=which), info


def campaign(joint_steps: float, robots: int, steps: int, dtype, seed0: int,
             device_actions: bool = False, max_seconds: float = np.inf, progress=None,
             start: str = "rest", shared: bool = False, freqs: tuple = FREQS,
             which: str = "base"):
    """Check chunks until ``joint_steps`` (or, after a chunk, until ``max_seconds``
    have passed: then fewer, as reported); ``progress(dict)`` after each chunk;
    ``shared``: one limit set and dt per chunk (:func:`_draw_robots`)."""
    per_chunk = robots * N_JOINTS * steps
    chunks = max(int(np.ceil(joint_steps / per_chunk)), 1)
    worst_all = np.full(4, -np.inf)
    local_all = np.full(2, -np.inf)
    counts_all = np.zeros(3, np.int64)
    cases = []  # (worst fraction, field, seed, robot)
    flagged = []  # the first MAX_FLAGGED_LISTED flagged robot-joints
    moving = violating = 0
    t0 = time.perf_counter()
    for c in range(chunks):
        seed = seed0 + c
        out, info = _run(seed, robots, steps, dtype, device_actions, start=start, shared=shared,
                         freqs=freqs, which=which)
        moving += info.get("moving", 0)
        worst, local, counts, flags = jax.device_get(out)
        worst_all = np.maximum(worst_all, worst.reshape(4, -1).max(1))
        local_all = np.maximum(local_all, local)
        counts_all += counts
        violating += int((worst.max(axis=0) > GUARANTEE[np.dtype(dtype)]).sum())
        per_robot = worst.max(axis=2)  # (4, robots)
        score = per_robot.max(0)
        for r in np.argsort(score)[-10:]:
            cases.append((float(score[r]), FIELDS[int(per_robot[:, r].argmax())], seed, int(r)))
        cases = sorted(cases, reverse=True)[:10]
        for r, j in zip(*np.nonzero(flags.step >= 0)):
            if len(flagged) < MAX_FLAGGED_LISTED:
                flagged.append({"replay": f"{seed}:{r}", "joint": int(j), "freq": float(
                    info["freq"][r]), "step": int(flags.step[r, j]),
                    "status": int(flags.status[r, j]),
                    "before": flags.before[:, r, j].tolist(), "at": flags.at[:, r, j].tolist()})
        done = c + 1
        elapsed = time.perf_counter() - t0
        if progress is not None:
            progress({"chunk": done, "of": chunks, "joint_steps": done * per_chunk,
                      "seconds": elapsed, "worst": dict(zip(FIELDS, worst_all.tolist())),
                      "empty_nonfinite_flagged": counts_all.tolist(),
                      "violating_joints": violating})
        if elapsed > max_seconds:
            break
    seconds = time.perf_counter() - t0
    return {"range": which, "start": start, "limits": "shared" if shared else "random",
            "moving_joints": moving, "joint_steps": done * per_chunk,
            "chunks": done, "robots": robots, "freqs": list(freqs),
            "steps": steps, "dtype": np.dtype(dtype).name, "seconds": seconds,
            "actions": "device" if device_actions else "host",
            "worst": dict(zip(FIELDS, map(float, worst_all))),
            "worst_from_stored_state": {"pos": float(local_all[0]), "vel": float(local_all[1])},
            "empty_ranges": int(counts_all[0]), "nonfinite_outputs": int(counts_all[1]),
            "flagged_states": int(counts_all[2]), "violating_joints": violating,
            "worst_cases": [{"fraction": f, "field": k, "replay": f"{s}:{r}"}
                            for f, k, s, r in cases], "flagged": flagged}


def replay(spec: str, robots: int, steps: int, dtype, device_actions: bool = False,
           start: str = "rest", shared: bool = False, freqs: tuple = FREQS,
           which: str = "base") -> None:
    """One robot of a chunk again. With ``shared``, alone it runs the flat
    layout, whose rounding may differ from the joint-major layout's of the
    whole chunk, so a flag may not recur (seen: a flagged robot of the
    session 39 float32 campaign replayed with none)."""
    seed, robot = (int(x) for x in spec.split(":"))
    (worst, _, counts, _), info = _run(seed, robots, steps, dtype, device_actions,
                                    select=np.array([robot]), start=start, shared=shared,
                                    freqs=freqs, which=which)
    print(f"seed {seed} robot {robot}: {info['freq'][robot]:.3f} Hz, "
          f"mode {MODES[int(info['mode'][robot])]}, jerk factors {info['jerk_factor'][robot]}")
    for k, name in enumerate(FIELDS):
        print(f"  worst signed {name} excess per joint: {np.asarray(worst[k, 0])}")
    print(f"  empty ranges {int(counts[0])}, non-finite {int(counts[1])}, "
          f"flagged {int(counts[2])}")


def _parse_freqs(text: str) -> tuple:
    """``LO,HI`` (Hz) as a pair of floats; ValueError naming ``--freqs`` unless
    ``0 < LO <= HI`` and both finite."""
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"--freqs: expected LO,HI in Hz, got {text!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 < lo <= hi):
        raise ValueError(f"--freqs: need 0 < LO <= HI, both finite; got {text!r}")
    return lo, hi


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--joint-steps", type=float, default=1e7)
    parser.add_argument("--robots", type=int, default=512)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--replay", default=None, help="SEED:ROBOT of a reported case")
    parser.add_argument("--device-actions", action="store_true",
                        help="draw the per-step actions on the device (for accelerators: "
                             "no host-side (steps, robots, 7) arrays); other replays")
    parser.add_argument("--max-seconds", type=float, default=np.inf,
                        help="stop after the chunk that passes this wall time")
    parser.add_argument("--start", choices=["rest", "moving"], default="rest",
                        help="moving: random start velocities and accelerations where "
                             "their status is OK (draw_start)")
    parser.add_argument("--limits", choices=["random", "shared"], default="random",
                        help="shared: one random limit set, frequency and jerk factor per "
                             "chunk for all its robots (the joint-major layout)")
    parser.add_argument("--freqs", default=f"{FREQS[0]:g},{FREQS[1]:g}",
                        help="LO,HI: prediction frequencies (Hz), log-uniform between them")
    parser.add_argument("--range", choices=sorted(RANGES), default="base",
                        help="the range the robots follow: jaxsafe.safe_acceleration_range "
                        "(base), jaxsafe.chatter_acceleration_range or "
                        "jaxsafe.tight_acceleration_range (both float64 only)")
    parser.add_argument("--tag", default=None)
    args = parser.parse_args(argv)
    if args.range in FLOAT64_ONLY and args.dtype != "float64":
        parser.error(f"--range {args.range}: float64 only (pass --dtype float64)")
    shared = args.limits == "shared"
    freqs = _parse_freqs(args.freqs)
    dtype = np.dtype(args.dtype).type
    if args.replay:
        replay(args.replay, args.robots, args.steps, dtype, args.device_actions, args.start,
               shared, freqs, args.range)
        return 0
    out = campaign(args.joint_steps, args.robots, args.steps, dtype, args.seed,
                   args.device_actions, args.max_seconds,
                   progress=lambda d: print(json.dumps(d), flush=True), start=args.start,
                   shared=shared, freqs=freqs, which=args.range)
    info = machine()
    out["machine"] = info
    start_line = ("Start: at rest at a random position inside the limits." if args.start == "rest"
                  else f"Start: moving (`--start moving`): {out['moving_joints']} of "
                  f"{out['chunks'] * out['robots'] * N_JOINTS} joints start at a random velocity "
                  "and acceleration whose status is OK, the others at rest.")
    title = "" if args.range == "base" else f", {args.range} range"
    lines = [f"# Safety campaign ({out['dtype']}{title})", "", f"Machine: {info}", "",
             f"joint-steps checked: {out['joint_steps']:.3e} in {out['seconds']:.1f} s "
             f"({out['chunks']} chunks of {out['robots']} robots x 7 joints x {out['steps']} "
             f"steps; {freqs[0]:g}-{freqs[1]:g} Hz, jerk factor 0.2-1.0, random asymmetric limits"
             + (", one set, frequency and jerk factor per chunk for all its robots"
                if shared else "") + ")", "",
             start_line, "",
             "Worst signed excess over the limits as a fraction of the span (> 0: a violation;",
             "<= 0: none, and how close the motion came): of the commanded setpoint",
             "trajectory integrated exactly (float64) from the start, and of each interval from",
             "the state the rollout stored (double-word `step_compensated`, so the two agree",
             "to about 1e-11 of the span even in float32).", "",
             "| limit | setpoint trajectory | from stored state |", "|---|---|---|"]
    local = out["worst_from_stored_state"]
    lines += [f"| {k} | {v:.3e} | {local[k]:.3e} |" if k in local else f"| {k} | {v:.3e} | - |"
              for k, v in out["worst"].items()]
    lines += ["", f"empty ranges: {out['empty_ranges']}, non-finite outputs: "
              f"{out['nonfinite_outputs']}, flagged states: {out['flagged_states']}; "
              f"joints past the guarantee ({GUARANTEE[np.dtype(dtype)]:g} of the span): "
              f"{out['violating_joints']}", "",
              "Ten robots closest to (or beyond) a limit (replay: "
              "`python benchmarks/safety_campaign.py --replay S:R "
              f"--robots {out['robots']} --steps {out['steps']} --dtype {out['dtype']}"
              f"{' --device-actions' if out['actions'] == 'device' else ''}"
              f"{' --start moving' if args.start == 'moving' else ''}"
              f"{' --limits shared' if shared else ''}"
              f"{'' if args.range == 'base' else f' --range {args.range}'}"
              f"{'' if freqs == FREQS else f' --freqs {args.freqs}'}`):", ""]
    lines += [f"- {c['fraction']:.3e} ({c['field']}), replay {c['replay']}"
              for c in out["worst_cases"]]
    if out["flagged"]:
        lines += ["", f"Flagged robot-joints (the first {MAX_FLAGGED_LISTED} at most, by chunk and "
                  "robot; their states before and at the flag are in the json):", "",
                  "| replay | joint | Hz | step | status |", "|---|---|---|---|---|"]
        lines += [f"| {f['replay']} | {f['joint']} | {f['freq']:.3f} | {f['step']} | "
                  f"{f['status']} |" for f in out["flagged"]]
    text = "\n".join(lines) + "\n"
    print(text)
    tag = ((args.tag or info["platform"]) + ("" if args.range == "base" else f"_{args.range}")
           + ("_moving" if args.start == "moving" else "")
           + ("_shared" if shared else "")
           + ("" if freqs == FREQS else f"_{freqs[0]:g}to{freqs[1]:g}hz"))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"safety_campaign_{out['dtype']}_{tag}.md").write_text(text)
    (RESULTS / f"safety_campaign_{out['dtype']}_{tag}.json").write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
