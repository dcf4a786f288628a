"""The PPO networks of a preset: brax's, or a policy shared across joints.

``policy_architecture`` (a preset field) picks the policy network:

* ``"mlp"``: brax's ``make_ppo_networks`` unchanged (one MLP over the whole
  observation);
* ``"per_joint"``: one small MLP applied to every joint with the same
  weights. Its input for joint ``j`` is that joint's entries of the
  observation's per-joint blocks, the global entries after them, and a
  one-hot of ``j`` (so joints with other limits can still act differently);
  it outputs the joint's two parameters of brax's tanh-normal distribution
  (location and scale). The value network stays brax's MLP;
* ``"prior_residual"``: brax's MLP policy whose location is added to the
  squash inverse of the task's prior action (``env.prior_action(obs)``, on the
  raw observation; ball on plate: the reference-following controller of the
  "no adaptations" baseline). Its last layer starts at zero, so the untrained
  deterministic policy is the prior and PPO learns the adaptations to it. The
  action still maps linearly onto the safe range: only the policy's starting
  point changes, never the environment.

The per-joint policy needs the observation laid out as ``K`` blocks of
``n_joints`` entries (one entry per joint each) followed by ``G`` global
entries, ``K = obs_size // n_joints``: velocity maximization's layout (position,
velocity, acceleration and the two range ends per joint, then the episode
fraction: ``K = 5, G = 1``). Velocity maximization's optimal policy acts on
each joint from that joint's state and range alone (``train/reference.py``),
which this architecture can express with 7 times the data per weight.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
from brax.training import networks as brax_networks
from brax.training import types
from brax.training.agents.ppo import networks as ppo_networks
from flax import linen

from train.presets import POLICY_ARCHITECTURES, TANH_MIN_STD

__all__ = ["make_ppo_networks", "per_joint_layout", "prior_kwargs", "floored_preprocessor",
           "PRIOR_CLIP"]

# The prior action is clipped into +-PRIOR_CLIP before the squash inverse
# (atanh): a prior at the edge of [-1, 1] would need an infinite location.
# atanh(0.995) = 3.0, so the residual can still move the action both ways,
# and the clip moves the prior by at most 0.5% of the range's half width.
PRIOR_CLIP = 0.995


def per_joint_layout(obs_size: int, n_joints: int) -> tuple[int, int]:
    """``(K, G)``: per-joint blocks and global entries of a flat observation."""
    if n_joints <= 0 or obs_size < n_joints:
        raise ValueError(f"per_joint policy: observation of {obs_size} entries cannot hold "
                         f"a block of {n_joints} joints")
    blocks = obs_size // n_joints
    return blocks, obs_size - blocks * n_joints


class _PerJointMLP(linen.Module):
    """``(..., obs_size) -> (..., 2 n_joints)``: [locations, scales], brax's order."""

    n_joints: int
    hidden: Sequence[int]
    activation: Any = linen.swish

    @linen.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        n = self.n_joints
        blocks, n_global = per_joint_layout(obs.shape[-1], n)
        lead = obs.shape[:-1]
        per = obs[..., :blocks * n].reshape(*lead, blocks, n)
        per = jnp.swapaxes(per, -1, -2)  # (..., n, K)
        glob = jnp.broadcast_to(obs[..., None, blocks * n:], (*lead, n, n_global))
        ident = jnp.broadcast_to(jnp.eye(n, dtype=obs.dtype), (*lead, n, n))
        x = jnp.concatenate([per, glob, ident], axis=-1)
        x = brax_networks.MLP(layer_sizes=[*self.hidden, 2], activation=self.activation,
                              kernel_init=jax.nn.initializers.lecun_uniform())(x)
        return jnp.concatenate([x[..., 0], x[..., 1]], axis=-1)


def _flat_size(obs_size: types.ObservationSize) -> int:
    """An int from brax's observation size (an int, a shape, or a dict with "state")."""
    if isinstance(obs_size, Mapping):
        obs_size = obs_size["state"]
    if isinstance(obs_size, tuple):
        if len(obs_size) != 1:
            raise ValueError(f"per_joint policy: needs a flat observation, got shape {obs_size}")
        obs_size = obs_size[0]
    return int(obs_size)


def _feed_forward(module: linen.Module, preprocess, obs_size: int,
                  post=None) -> brax_networks.FeedForwardNetwork:
    """brax's init/apply pair for ``module`` on preprocessed observations.

    ``post(obs, out)``, if given, maps the module's output (with the raw
    observation at hand) to the network's output.
    """

    def apply(processor_params, policy_params, obs):
        out = module.apply(policy_params, preprocess(obs, processor_params))
        return out if post is None else post(obs, out)

    def init(key):
        return module.init(key, jnp.zeros((1, obs_size)))

    return brax_networks.FeedForwardNetwork(init=init, apply=apply)


def _per_joint_policy(obs_size: types.ObservationSize, action_size: int, preprocess, hidden,
                      activation) -> brax_networks.FeedForwardNetwork:
    obs_size = _flat_size(obs_size)
    per_joint_layout(obs_size, action_size)  # eager check
    module = _PerJointMLP(n_joints=action_size, hidden=tuple(hidden), activation=activation)
    return _feed_forward(module, preprocess, obs_size)


class _ResidualHead(linen.Module):
    """``(..., obs) -> (..., 2 n)``: brax's MLP body, then a zero-initialized last layer."""

    n_outputs: int
    hidden: Sequence[int]
    activation: Any = linen.swish

    @linen.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        x = brax_networks.MLP(layer_sizes=list(self.hidden), activation=self.activation,
                              kernel_init=jax.nn.initializers.lecun_uniform(),
                              activate_final=True)(obs)
        return linen.Dense(self.n_outputs, kernel_init=jax.nn.initializers.zeros)(x)


def _prior_residual_policy(obs_size: types.ObservationSize, action_size: int, preprocess,
                           hidden, activation, prior,
                           noise_std: float | None) -> brax_networks.FeedForwardNetwork:
    obs_size = _flat_size(obs_size)
    module = _ResidualHead(n_outputs=2 * action_size, hidden=tuple(hidden),
                           activation=activation)
    # softplus(offset) + TANH_MIN_STD = noise_std where the head outputs 0.
    offset = 0.0 if noise_std is None else math.log(math.expm1(noise_std - TANH_MIN_STD))

    def add_prior(obs, out):
        base = jnp.arctanh(jnp.clip(prior(obs), -PRIOR_CLIP, PRIOR_CLIP))
        return jnp.concatenate([base + out[..., :action_size],
                                offset + out[..., action_size:]], -1)

    return _feed_forward(module, preprocess, obs_size, post=add_prior)


def prior_kwargs(policy_architecture: str, env: Any) -> dict[str, Any]:
    """The extra :func:`make_ppo_networks` argument of ``policy_architecture`` on ``env``.

    ``{"policy_prior": env.prior_action}`` for ``"prior_residual"`` (a
    ``ValueError`` naming the field if the environment has no prior), else ``{}``.
    """
    if policy_architecture != "prior_residual":
        return {}
    prior = getattr(env, "prior_action", None)
    if not callable(prior):
        raise ValueError(f"preset.policy_architecture 'prior_residual' needs an environment "
                         f"with a prior action; {type(env).__name__} has none")
    return {"policy_prior": prior}


def floored_preprocessor(preprocess: types.PreprocessObservationFn,
                         std_min: float | None) -> types.PreprocessObservationFn:
    """``preprocess`` with the normalizer's std raised to at least ``std_min``.

    For brax's running-statistics normalizer (parameters with a ``std``); any
    other preprocessor, or ``std_min=None``, is returned as it is.
    """
    if std_min is None:
        return preprocess

    def fn(obs, params):
        if hasattr(params, "std"):
            params = params.replace(std=jax.tree_util.tree_map(
                lambda s: jnp.maximum(s, std_min), params.std))
        return preprocess(obs, params)

    return fn


def make_ppo_networks(observation_size: types.ObservationSize, action_size: int,
                      preprocess_observations_fn: types.PreprocessObservationFn
                      = types.identity_observation_preprocessor,
                      *, policy_architecture: str = "mlp", policy_prior=None,
                      observation_std_min: float | None = None,
                      prior_noise_std: float | None = None,
                      **kwargs: Any) -> ppo_networks.PPONetworks:
    """brax's ``make_ppo_networks`` (same arguments) with the policy ``policy_architecture``.

    ``policy_prior``: ``prior(obs) -> action`` in [-1, 1], ``(..., action_size)``
    from the raw observation; required by (and only by) ``"prior_residual"``
    (:func:`prior_kwargs` gives it from the environment).
    ``observation_std_min``: :func:`floored_preprocessor`'s floor, for the
    policy and the value network alike. ``prior_noise_std``: the
    ``"prior_residual"`` policy's initial std before the squash (``None``:
    brax's, 0.694); only that architecture takes it.
    """
    if observation_std_min is not None and not observation_std_min > 0:
        raise ValueError(f"observation_std_min must be > 0 or None, got {observation_std_min!r}")
    preprocess_observations_fn = floored_preprocessor(preprocess_observations_fn,
                                                      observation_std_min)
    nets = ppo_networks.make_ppo_networks(observation_size, action_size,
                                          preprocess_observations_fn, **kwargs)
    if policy_architecture not in POLICY_ARCHITECTURES:
        raise ValueError(f"policy_architecture must be one of {POLICY_ARCHITECTURES}, "
                         f"got {policy_architecture!r}")
    if prior_noise_std is not None and not (policy_architecture == "prior_residual"
                                            and prior_noise_std > TANH_MIN_STD):
        raise ValueError(f"prior_noise_std must be > {TANH_MIN_STD}, with policy_architecture "
                         f"'prior_residual' only (got {prior_noise_std!r}, "
                         f"{policy_architecture!r})")
    if (policy_prior is not None) != (policy_architecture == "prior_residual"):
        raise ValueError("policy_prior is needed by, and only by, policy_architecture "
                         f"'prior_residual' (got {policy_architecture!r})")
    if policy_architecture == "mlp":
        return nets
    if kwargs.get("distribution_type", "tanh_normal") != "tanh_normal":
        raise ValueError(f"policy_architecture {policy_architecture!r} needs the tanh_normal "
                         "distribution")
    hidden = kwargs.get("policy_hidden_layer_sizes", (32,) * 4)
    activation = kwargs.get("activation", linen.swish)
    if policy_architecture == "per_joint":
        policy = _per_joint_policy(observation_size, action_size, preprocess_observations_fn,
                                   hidden, activation)
    else:
        policy = _prior_residual_policy(observation_size, action_size,
                                        preprocess_observations_fn, hidden, activation,
                                        policy_prior, prior_noise_std)
    return nets.replace(policy_network=policy)
