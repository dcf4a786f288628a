"""A throwaway kinematic velocity-maximization env with the envs contract (tests only).

Used until the ``envs`` branch lands: a brax ``Env`` over the iiwa limits whose
action goes through ``jaxsafe``'s safe range; reward and ``metrics['velocity']``
are the mean normalized |v| at the step's end, ``violation`` the continuous-time
check of the step's interval.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

import jaxsafe as js


class Setpoint(NamedTuple):
    pos: jax.Array
    vel: jax.Array
    acc: jax.Array


class ToyState(NamedTuple):
    setpoint: Setpoint


class ToyVelocityMax(Env):
    def __init__(self, freq: float = 20.0, episode_seconds: float = 5.0, jerk_factor: float = 1.0):
        self.dt = 1.0 / freq
        self.limits = js.JointLimits.iiwa7(self.dt, jerk_factor, dtype=jnp.float32)
        self.episode_length = round(episode_seconds * freq)

    def _obs(self, p, v, a):
        lim = self.limits
        return jnp.concatenate([p / lim.pos_max, v / lim.vel_max, a / lim.acc_max], axis=-1)

    def reset(self, rng: jax.Array) -> State:
        z = jnp.zeros(7, jnp.float32)
        m = {k: jnp.zeros((), jnp.float32) for k in ("velocity", "violation", "max_pos",
                                                      "max_vel")}
        return State(pipeline_state=ToyState(Setpoint(z, z, z)), obs=self._obs(z, z, z),
                     reward=jnp.zeros((), jnp.float32), done=jnp.zeros((), jnp.float32),
                     metrics=m, info={})

    def step(self, state: State, action: jax.Array) -> State:
        p, v, a = state.pipeline_state.setpoint
        lim, dt = self.limits, jnp.float32(self.dt)
        lo, hi = js.safe_acceleration_range(lim, dt, p, v, a)
        a1 = js.action_to_acceleration(jnp.clip(action, -1.0, 1.0), lo, hi)
        ex = js.interval_extrema(p, v, a, a1, dt)
        p1, v1 = js.step(p, v, a, a1, dt)
        tol = 1e-4
        viol = ((ex.pos_max > lim.pos_max + tol) | (ex.pos_min < lim.pos_min - tol)
                | (ex.vel_max > lim.vel_max + tol) | (ex.vel_min < lim.vel_min - tol)).any()
        vel = jnp.mean(jnp.abs(v1) / lim.vel_max)
        metrics = {"velocity": vel, "violation": viol.astype(jnp.float32),
                   "max_pos": jnp.max(jnp.maximum(ex.pos_max, -ex.pos_min) / lim.pos_max),
                   "max_vel": jnp.max(jnp.maximum(ex.vel_max, -ex.vel_min) / lim.vel_max)}
        state.metrics.update(metrics)
        return state.replace(pipeline_state=ToyState(Setpoint(p1, v1, a1)),
                             obs=self._obs(p1, v1, a1), reward=vel)

    @property
    def observation_size(self) -> int:
        return 21

    @property
    def action_size(self) -> int:
        return 7

    @property
    def backend(self) -> str:
        return "kinematic"
