"""Training presets as data: one frozen :class:`Preset` per name in :data:`PRESETS`.

A preset fixes everything about a run except the task, the decision frequency
and the action mode, which come from the command line. Two presets:

* ``smoke``: the README's main job. CPU, kinematic backend, about 4 minutes
  of training on a 2-core machine; it must visibly learn (the average
  normalized velocity of velocity maximization at 20 Hz rises from 0.30, the
  initial deterministic policy, and 0.41, random actions, to about 0.87
  measured, see the README; the paper's is 0.880).
* ``paper``: the settings behind the reported results, for one GPU (H100
  class). Thousands of parallel environments; a wall-clock budget
  (``max_seconds``) stops training at the first evaluation past it, so that a
  run, compilation included, fits in about 5 minutes whatever the card.

Frequency scaling: the discount is set from a horizon in seconds,
``discounting = exp(-dt / horizon_seconds)``, so that 20 Hz and 240 Hz weigh
the future over the same time; the step budget is given in trajectories
(episodes) so that 240 Hz gets 12x the steps of 20 Hz for the same number of
episodes of 5 s.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

__all__ = ["Preset", "PRESETS", "get_preset", "ppo_kwargs", "network_kwargs",
           "num_timesteps", "ACTION_DISTRIBUTIONS", "LR_SCHEDULES", "POLICY_ARCHITECTURES",
           "PER_JOINT_TASKS", "PRIOR_TASKS", "TANH_MIN_STD"]


ACTION_DISTRIBUTIONS = ("tanh_normal", "normal")
# brax's tanh-normal std is ``softplus(raw) + TANH_MIN_STD`` (the default
# ``min_std`` of its ``NormalTanhDistribution``): a prior_residual policy's
# initial std (``prior_noise_std``) is an offset on ``raw``, whose head starts
# at zero (train/networks.py).
TANH_MIN_STD = 0.001
LR_SCHEDULES = (None, "ADAPTIVE_KL")
POLICY_ARCHITECTURES = ("mlp", "per_joint", "prior_residual")  # train/networks.py
# The tasks whose observation has the per-joint layout that "per_joint" reads.
PER_JOINT_TASKS = ("velocity_max",)
# The tasks whose environment has a prior action ("prior_residual").
PRIOR_TASKS = ("ball_on_plate", "ball_on_plate_in_place", "ball_on_plate_on_plate")


@dataclasses.dataclass(frozen=True)
class Preset:
    """PPO and run settings; see the module docstring for the two instances.

    Fields, brax ``ppo.train`` names where they map one to one:

    ``backend``: environment backend (``"kinematic"`` or ``"mjx"``), ``None`` for
    the environment's default (velocity_max: kinematic; ball_on_plate: mjx).
    ``trajectories``: training budget in episodes; ``num_timesteps`` is
    ``trajectories * episode_length``. ``max_seconds``: wall-clock budget (s)
    checked at each evaluation, ``None`` for none. ``num_envs``: parallel
    environments over all local devices (must divide by the device count).
    ``batch_size``, ``num_minibatches``, ``unroll_length``,
    ``num_updates_per_batch``, ``learning_rate``, ``entropy_cost``,
    ``reward_scaling``, ``max_grad_norm``, ``normalize_observations``,
    ``clipping_epsilon``, ``gae_lambda``: PPO (brax's meaning).
    ``horizon_seconds``: discount horizon (s), see the module docstring.
    ``num_evals``: evaluations (and checkpoints) over the run, the first at
    step 0. ``num_eval_envs``: episodes per evaluation (deterministic policy).
    ``policy_hidden``, ``value_hidden``: MLP layer widths. ``seed``: PRNG seed.
    ``action_distribution``: the policy's, ``"tanh_normal"`` (brax's default:
    actions squashed into (-1, 1)) or ``"normal"`` (unsquashed; the
    environment clips actions into [-1, 1]; its std is one learned
    parameter per action, in log space so that it stays positive).
    ``init_noise_std``: a ``"normal"`` policy's initial std (brax's
    ``"tanh_normal"`` policy outputs its std from the network, state by
    state, and ignores it). ``learning_rate_schedule``: ``None`` (constant) or
    ``"ADAPTIVE_KL"`` (brax: the rate adapts to keep the KL per update near
    ``desired_kl``). ``policy_architecture``: ``"mlp"`` (brax's) or
    ``"per_joint"`` (one MLP shared by the joints, :mod:`train.networks`;
    tanh-normal policies on velocity maximization's observation layout) or
    ``"prior_residual"`` (brax's MLP added to the task's prior action;
    tanh-normal, tasks in ``PRIOR_TASKS``). ``observation_std_min``: floor of
    the observation normalizer's std (see the field's comment).
    ``prior_noise_std``: a ``"prior_residual"`` policy's initial std before
    the squash (``None``: brax's, ``softplus(0) + 0.001 = 0.694``, what an
    untrained zero last layer gives); > 0.001, brax's floor on that std.
    """

    description: str
    backend: str | None
    trajectories: int
    max_seconds: float | None
    num_envs: int
    batch_size: int
    num_minibatches: int
    unroll_length: int
    num_updates_per_batch: int
    learning_rate: float
    entropy_cost: float
    reward_scaling: float
    max_grad_norm: float | None
    normalize_observations: bool
    clipping_epsilon: float
    gae_lambda: float
    horizon_seconds: float
    num_evals: int
    num_eval_envs: int
    policy_hidden: tuple[int, ...]
    value_hidden: tuple[int, ...]
    seed: int = 0
    action_distribution: str = "tanh_normal"
    init_noise_std: float = 1.0
    learning_rate_schedule: str | None = None
    desired_kl: float = 0.01
    policy_architecture: str = "mlp"
    # Every observation entry is O(1) by construction (the environments scale
    # each to [-1, 1] by its limit, the plate's size, ...), so an entry whose
    # spread stays below 1% of that carries nothing for the policy; brax's
    # normalizer floors the std at only 1e-6 and would amplify the float noise
    # of such an entry up to 1e6-fold (ball on plate: the action range's ends
    # sit at +-1 within 4e-6, and a range narrowed near a limit became an input
    # of 3e4, driving the PPO KL to 4e4-5e10 per update). None: brax's floor.
    observation_std_min: float | None = 1e-2
    # Exploration of a prior_residual policy around its prior. Long steps make
    # the action coarse: at 2.5 Hz the action range spans about the whole
    # acceleration range, and with the untrained std (0.694 before the squash)
    # ball on plate's runs failed tracking in 36-95% of the evaluations after
    # training began; at 0.05 they did not (README, ball on plate at 2.5 Hz).
    prior_noise_std: float | None = None

    def replace(self, **changes: Any) -> Preset:
        """A copy with ``changes`` applied (``ValueError`` for an unknown field)."""
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ValueError(f"preset: unknown field(s) {unknown}; known: {sorted(known)}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Preset:
        data = dict(data)
        for key in ("policy_hidden", "value_hidden"):
            data[key] = tuple(data[key])
        return cls(**data)


# Chosen on the 2-core CPU (velocity_max, 20 Hz, safe; brax PPO): with 512
# envs, 8 minibatches x 8 passes and lr 3e-3, 1.2M steps reached 0.80 average
# velocity from 0.29 (lr 1e-3 0.80; 4 x 4 passes at 400k steps 0.55-0.62).
# Half the envs and minibatches (twice the updates per step) with the paper
# preset's networks: 0.83 at 420k steps, 0.86 at 840k, 0.869 over 1000
# evaluation episodes after 2.5M (0.763 before; the preset's own run is in
# benchmarks/results/paper_tables.md).
_SMOKE = Preset(
    description="CPU, kinematic backend, about 4 minutes on 2 cores; must visibly learn",
    # The environment's default: velocity_max's is the kinematic backend (the
    # CPU-fast one); ball on plate has only mjx, which "kinematic" would refuse.
    backend=None,
    trajectories=12_000,
    max_seconds=None,
    num_envs=256,
    batch_size=256,
    num_minibatches=4,
    unroll_length=10,
    num_updates_per_batch=8,
    learning_rate=3e-3,
    entropy_cost=1e-3,
    reward_scaling=1.0,
    max_grad_norm=1.0,
    normalize_observations=True,
    clipping_epsilon=0.2,
    gae_lambda=0.95,
    horizon_seconds=1.0,
    num_evals=7,
    num_eval_envs=64,
    policy_hidden=(64, 64),
    value_hidden=(128, 128),
    # Session 10, same settings otherwise, 1.2M steps, two seeds: 0.872 and
    # 0.861 with the adaptive rate, 0.855 and 0.828 with lr 3e-3 held.
    learning_rate_schedule="ADAPTIVE_KL",
)

# The smoke settings scaled to one GPU: 16x the environments, 4x the
# minibatch, 4x the minibatches (163 840 steps per update, 128 SGD steps),
# the same networks. The budget is the wall clock: training stops at the first
# evaluation after 240 s (compilation included), so that a run ends within
# ~5 minutes whatever the card's speed; 1M trajectories (1e8 steps at 20 Hz)
# is only an upper bound. 41 evaluations: one every 1/40 of that bound, for
# the stop's granularity and the convergence point's resolution.
_PAPER = _SMOKE.replace(
    description="one GPU (H100 class), the settings behind the reported results",
    backend=None,
    trajectories=1_000_000,
    max_seconds=240.0,
    num_envs=4096,
    batch_size=1024,
    num_minibatches=16,
    num_evals=41,
    num_eval_envs=256,
    policy_hidden=(64, 64),
    value_hidden=(128, 128),
    # The rate held at 3e-3, as in the one GPU run so far (0.884 at 20 Hz,
    # README); the smoke preset's adaptive rate is untried on a GPU.
    learning_rate_schedule=None,
)

PRESETS: dict[str, Preset] = {"smoke": _SMOKE, "paper": _PAPER}


def get_preset(name: str) -> Preset:
    """The preset called ``name`` (``ValueError`` naming ``preset`` if unknown)."""
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
    return PRESETS[name]


def num_timesteps(preset: Preset, episode_length: int) -> int:
    """Environment steps of the run: ``trajectories * episode_length``."""
    return int(preset.trajectories) * int(episode_length)


def discounting(preset: Preset, freq: float) -> float:
    """Per-step discount ``exp(-dt / horizon_seconds)`` at ``freq`` Hz."""
    return math.exp(-1.0 / (freq * preset.horizon_seconds))


def ppo_kwargs(preset: Preset, freq: float, episode_length: int) -> dict[str, Any]:
    """Keyword arguments of brax ``ppo.train`` that the preset fixes."""
    return {
        "num_timesteps": num_timesteps(preset, episode_length),
        "episode_length": int(episode_length),
        "num_envs": preset.num_envs,
        "batch_size": preset.batch_size,
        "num_minibatches": preset.num_minibatches,
        "unroll_length": preset.unroll_length,
        "num_updates_per_batch": preset.num_updates_per_batch,
        "learning_rate": preset.learning_rate,
        "entropy_cost": preset.entropy_cost,
        "reward_scaling": preset.reward_scaling,
        "max_grad_norm": preset.max_grad_norm,
        "normalize_observations": preset.normalize_observations,
        "clipping_epsilon": preset.clipping_epsilon,
        "gae_lambda": preset.gae_lambda,
        "discounting": discounting(preset, freq),
        "num_evals": preset.num_evals,
        "num_eval_envs": preset.num_eval_envs,
        "deterministic_eval": True,
        "seed": preset.seed,
        "learning_rate_schedule": preset.learning_rate_schedule,
        "desired_kl": preset.desired_kl,
    }


def network_kwargs(preset: Preset) -> dict[str, Any]:
    """Keyword arguments of :func:`train.networks.make_ppo_networks` that the preset fixes."""
    return {"policy_hidden_layer_sizes": tuple(preset.policy_hidden),
            "value_hidden_layer_sizes": tuple(preset.value_hidden),
            "distribution_type": preset.action_distribution,
            # brax's "scalar" std is used as it is (softplus only under tanh):
            # a normal policy's std must live in log space to stay positive.
            "noise_std_type": "log" if preset.action_distribution == "normal" else "scalar",
            "init_noise_std": preset.init_noise_std,
            "policy_architecture": preset.policy_architecture,
            "observation_std_min": preset.observation_std_min,
            "prior_noise_std": preset.prior_noise_std}
