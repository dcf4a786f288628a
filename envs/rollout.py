"""Batched episodes of any environment here, for tests, evaluation and benchmarks."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

__all__ = ["Episodes", "random_policy", "episodes"]

Policy = Callable[[jax.Array, jnp.ndarray], jnp.ndarray]


class Episodes(NamedTuple):
    """``num_steps`` decision steps of ``num_envs`` environments.

    ``first``: the states after reset (batched). ``last``: the states after
    the last step. ``metrics``: each metric ``(num_steps, num_envs)``.
    ``reward``: ``(num_steps, num_envs)``. ``acc``: the setpoint chosen at
    every step, ``(num_steps, num_envs, n_joints)`` (check it in continuous
    time with :func:`jaxsafe.trajectory_violations` from ``first``'s setpoint).
    """

    first: State
    last: State
    metrics: dict
    reward: jnp.ndarray
    acc: jnp.ndarray


def random_policy(key: jax.Array, obs: jnp.ndarray, action_size: int) -> jnp.ndarray:
    """Actions uniform in [-1, 1], ``(num_envs, action_size)``."""
    return jax.random.uniform(key, (obs.shape[0], action_size), obs.dtype, -1.0, 1.0)


def episodes(env: Env, key: jax.Array, num_envs: int, num_steps: int,
             policy: Policy | None = None) -> Episodes:
    """Reset ``num_envs`` environments and step them ``num_steps`` times.

    ``policy(key, obs) -> action`` acts on the batch (``obs`` is
    ``(num_envs, observation_size)``); the default is :func:`random_policy`.
    No auto-reset: run ``num_steps = env.episode_length`` for whole episodes.
    Wrap the call in ``jax.jit`` (with ``env``, ``num_envs``, ``num_steps`` and
    ``policy`` static) to compile it once.
    """
    if policy is None:
        policy = lambda k, obs: random_policy(k, obs, env.action_size)
    reset_key, run_key = jax.random.split(key)
    first = jax.vmap(env.reset)(jax.random.split(reset_key, num_envs))
    step = jax.vmap(env.step)

    def body(state, k):
        state = step(state, policy(k, state.obs))
        return state, (state.metrics, state.reward, state.pipeline_state.setpoint.acc)

    last, (metrics, reward, acc) = jax.lax.scan(body, first, jax.random.split(run_key, num_steps))
    return Episodes(first, last, metrics, reward, acc)
