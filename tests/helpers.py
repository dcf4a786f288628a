"""Shared test helpers: limit sets, action sequences, an independent checker,
reachable iiwa states and the compacted solve's undecided share."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxsafe as js
from jaxsafe import certificates, search

FREQUENCIES = (1.0, 2.5, 4.0, 10.0, 20.0, 120.0, 240.0, 1000.0)


def random_limits(seed: int, n: int, dt: float, jerk_factor=(0.2, 1.0)) -> js.JointLimits:
    """Random asymmetric limits around the iiwa's scale.

    Position max 1..3 rad, min -(0.6..1.4) x max; velocity max 1..3.5 rad/s,
    acceleration max 5..25 rad/s^2, each min -(0.6..1.4) x its max; jerk max
    ``jerk_factor (acc_max - acc_min) / dt`` with the factor drawn from the
    given range, jerk min -(0.7..1.0) x jerk max.
    """
    rng = np.random.default_rng(seed)
    u = lambda lo, hi: rng.uniform(lo, hi, n)
    pmax, vmax, amax = u(1.0, 3.0), u(1.0, 3.5), u(5.0, 25.0)
    pmin, vmin, amin = -pmax * u(0.6, 1.4), -vmax * u(0.6, 1.4), -amax * u(0.6, 1.4)
    jmax = u(*jerk_factor) * (amax - amin) / dt
    jmin = -jmax * u(0.7, 1.0)
    return js.JointLimits(pos_min=pmin, pos_max=pmax, vel_min=vmin, vel_max=vmax,
                          acc_min=amin, acc_max=amax, jerk_min=jmin, jerk_max=jmax)


def joint_limits(limits: js.JointLimits, j: int) -> dict:
    """Joint ``j``'s limits as the exact oracle takes them (a dict of floats)."""
    return {k: float(np.asarray(val)[j]) for k, val in vars(limits).items()}


def actions(mode: str, seed: int, steps: int, shape: tuple[int, ...], switch_prob: float = 0.1):
    """Action sequences in [-1, 1]: ``random``, ``bang`` (+-1, random switches), ``const``."""
    key = jax.random.PRNGKey(seed)
    if mode == "random":
        return jax.random.uniform(key, (steps, *shape), minval=-1.0, maxval=1.0)
    if mode == "bang":
        flips = jax.random.bernoulli(key, switch_prob, (steps, *shape))
        return jnp.cumprod(jnp.where(flips, -1.0, 1.0), axis=0)
    if mode == "const":
        level = jax.random.uniform(key, (1, *shape), minval=-1.0, maxval=1.0)
        return jnp.broadcast_to(level, (steps, *shape))
    raise ValueError(mode)


def reference_violations(limits: js.JointLimits, dt: float, pos, vel, acc, setpoints):
    """Worst continuous-time violation per limit, as a fraction of the span.

    Independent of the library: float64 numpy, the setpoint trajectory is
    re-integrated from its start, and each interval's position extrema are
    found from the velocity polynomial's roots by ``numpy.roots``-free closed
    form written here (the plain quadratic formula in long double).
    """
    lim = {k: np.asarray(v, np.float64) for k, v in vars(limits).items()}
    a_seq = np.asarray(setpoints, np.longdouble)
    p = np.asarray(pos, np.longdouble) * np.ones(a_seq.shape[1:], np.longdouble)
    v = np.asarray(vel, np.longdouble) * np.ones_like(p)
    a = np.asarray(acc, np.longdouble) * np.ones_like(p)
    T = np.longdouble(dt)
    worst = {k: np.zeros(p.shape) for k in ("pos", "vel", "acc", "jerk")}

    def excess(lo, hi, key):
        vmin, vmax = lim[f"{key}_min"], lim[f"{key}_max"]
        span = vmax - vmin
        with np.errstate(invalid="ignore"):
            over = np.maximum(np.maximum(hi - vmax, vmin - lo), 0.0) / span
        over = np.where(np.isfinite(span), over, 0.0)
        worst[key] = np.maximum(worst[key], np.asarray(over, np.float64))

    for a1 in a_seq:
        # v(t) = v + a t + (a1 - a) t^2 / (2T), p(t) = p + v t + a t^2/2 + (a1 - a) t^3/(6T)
        jerk = (a1 - a) / T
        cand_t = [np.zeros_like(p), np.full_like(p, T)]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_acc0 = np.where(jerk != 0, -a / jerk, 0.0)
            disc = a * a - 2 * jerk * v
            sq = np.sqrt(np.maximum(disc, 0))
            r1 = np.where(jerk != 0, (-a + sq) / jerk, np.where(a != 0, -v / a, 0.0))
            r2 = np.where(jerk != 0, (-a - sq) / jerk, 0.0)
        vel_t = [np.clip(np.nan_to_num(t_acc0), 0, T)]
        pos_t = [np.clip(np.nan_to_num(np.where(disc >= 0, r, 0.0)), 0, T) for r in (r1, r2)]
        vel_at = lambda t: v + a * t + jerk * t * t / 2
        pos_at = lambda t: p + v * t + a * t * t / 2 + jerk * t**3 / 6
        vs = np.stack([vel_at(t) for t in cand_t + vel_t])
        ps = np.stack([pos_at(t) for t in cand_t + pos_t])
        excess(vs.min(0), vs.max(0), "vel")
        excess(ps.min(0), ps.max(0), "pos")
        excess(a1, a1, "acc")
        excess(jerk, jerk, "jerk")
        p, v, a = pos_at(T), vel_at(T), a1
    return worst


def iiwa_rollout_states(dt: float, batch: int, steps: int, seed: int):
    """``(pos, vel, acc)``, each ``(steps * batch, 7)``: the states after each
    step of ``batch`` random iiwa rollouts from rest (actions uniform in
    [-1, 1], ``PRNGKey(seed)``)."""
    lim = js.JointLimits.iiwa7(dt)
    z = jnp.zeros((batch, 7))
    acts = jax.random.uniform(jax.random.PRNGKey(seed), (steps, batch, 7), minval=-1, maxval=1)
    tr = jax.jit(lambda a: js.rollout(lim, dt, z, z, z, a))(acts)
    return tuple(jnp.asarray(x[1:]).reshape(-1, 7) for x in (tr.pos, tr.vel, tr.acc))


def undecided_shares(lim: js.JointLimits, dt: float, pos, vel, acc) -> tuple[float, float]:
    """The share of the upper and of the lower sides that the compacted
    solve's first pass (``search._first_ends``) leaves undecided."""
    shares = []
    for side, sign in zip(certificates.sides(lim, dt, pos.dtype), (1.0, -1.0)):
        side = certificates.Side(*(jnp.broadcast_to(x, pos.shape).reshape(-1) for x in side))
        first = search._first_ends(side, jnp.full(pos.size, dt), sign * pos.reshape(-1),
                                   sign * vel.reshape(-1), sign * acc.reshape(-1),
                                   solver=js.Solver())
        shares.append(float(jnp.mean(jnp.isnan(first))))
    return tuple(shares)
