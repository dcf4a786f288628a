"""One training run: environment, brax PPO, logs, checkpoints, resume, final parameters.

A run folder holds::

    config.json           everything that defines the run (written first)
    environment.json      the environment's whole config, defaults included
    metrics.jsonl         one JSON line per evaluation: global step, wall time, metrics
    tb/                   TensorBoard event files (tensorboardX)
    checkpoints/<step>/   one checkpoint per evaluation (train.checkpoints)
    final/<step>/         the final parameters, same format
    summary.json          wall-clock segments, devices, steps, final evaluation metrics

``metrics.jsonl`` rows carry ``wall_s``: seconds since the run started,
summed over resumed segments and counting compilation, so that time to a
given reward is read from it directly.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from train import checkpoints
from train.presets import (
    ACTION_DISTRIBUTIONS,
    LR_SCHEDULES,
    PER_JOINT_TASKS,
    POLICY_ARCHITECTURES,
    PRIOR_TASKS,
    TANH_MIN_STD,
    Preset,
    get_preset,
    network_kwargs,
    ppo_kwargs,
)

__all__ = ["RunConfig", "TrainResult", "train", "make_env", "keep_metric_keys", "default_out",
           "load_run_config", "resolved_env_config"]

CONFIG = "config.json"
ENVIRONMENT = "environment.json"
METRICS = "metrics.jsonl"
SUMMARY = "summary.json"


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """What defines a run: task, environment config, preset (with overrides).

    ``env`` holds the environment's config fields passed to ``envs.make``
    (``freq``, ``action_mode``, ``backend`` and any others).
    """

    task: str
    preset_name: str
    preset: Preset
    env: dict[str, Any]
    init_from: str | None = None  # warm start: a checkpoint folder (see :func:`train`)

    @classmethod
    def create(cls, task: str, freq: float, action_mode: str, preset: str = "smoke",
               env_overrides: dict[str, Any] | None = None,
               preset_overrides: dict[str, Any] | None = None,
               init_from: str | pathlib.Path | None = None) -> RunConfig:
        """Validate eagerly (``ValueError`` naming the field) and build a config.

        ``init_from``: a checkpoint folder, or a run folder (its final
        parameters), to start the policy from; stored as the absolute path of
        the checkpoint folder.
        """
        if not isinstance(task, str) or not task:
            raise ValueError(f"task must be a non-empty string, got {task!r}")
        if isinstance(freq, bool) or not isinstance(freq, (int, float)) \
                or not math.isfinite(freq) or freq <= 0:
            raise ValueError(f"freq must be a finite number > 0, got {freq!r}")
        base = get_preset(preset)
        chosen = base.replace(**(preset_overrides or {}))
        _check_preset(chosen)
        if chosen.policy_architecture == "per_joint" and task not in PER_JOINT_TASKS:
            raise ValueError(f"preset.policy_architecture 'per_joint' reads the observation "
                             f"layout of {PER_JOINT_TASKS}, not of task {task!r}")
        if chosen.policy_architecture == "prior_residual" and task not in PRIOR_TASKS:
            raise ValueError(f"preset.policy_architecture 'prior_residual' needs a task with "
                             f"a prior action, {PRIOR_TASKS}, not {task!r}")
        env = {"freq": float(freq), "action_mode": action_mode}
        if chosen.backend is not None and _env_has_field(task, "backend"):
            env["backend"] = chosen.backend
        env.update(env_overrides or {})
        source = None if init_from is None else str(resolve_checkpoint(init_from))
        return cls(task=task, preset_name=preset, preset=chosen, env=env, init_from=source)

    def to_json(self) -> dict[str, Any]:
        data = {"task": self.task, "preset_name": self.preset_name,
                "preset": self.preset.to_dict(), "env": dict(self.env)}
        if self.init_from is not None:  # absent otherwise: older run folders stay equal
            data["init_from"] = self.init_from
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunConfig:
        return cls(task=data["task"], preset_name=data["preset_name"],
                   preset=Preset.from_dict(data["preset"]), env=dict(data["env"]),
                   init_from=data.get("init_from"))


def resolve_checkpoint(path: str | pathlib.Path) -> pathlib.Path:
    """The complete checkpoint that ``path`` names: a checkpoint folder itself,
    or a run folder's final parameters (else its latest checkpoint).
    ``ValueError`` naming ``init_from`` if there is none."""
    folder = pathlib.Path(path).resolve()
    if (folder / checkpoints.MANIFEST).is_file():
        return folder
    for root in (folder / "final", folder / "checkpoints"):
        if checkpoints.complete_checkpoints(root):
            return checkpoints.latest(root)
    raise ValueError(f"init_from: {path} is neither a complete checkpoint folder nor a run "
                     "folder with one")


def _env_has_field(task: str, field: str) -> bool:
    """Whether environment ``task``'s config has ``field`` (True if ``envs`` lacks the task)."""
    try:
        import envs
        return field in envs.default_config(task)
    except (ImportError, ValueError):
        return True


def _check_preset(p: Preset) -> None:
    positive = ("trajectories", "num_envs", "batch_size", "num_minibatches", "unroll_length",
                "num_updates_per_batch", "learning_rate", "horizon_seconds", "num_eval_envs",
                "init_noise_std", "desired_kl")
    for name in positive:
        value = getattr(p, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"preset.{name} must be > 0, got {value!r}")
    if p.num_evals < 2:
        raise ValueError(f"preset.num_evals must be >= 2 (one at step 0), got {p.num_evals!r}")
    if (p.batch_size * p.num_minibatches) % p.num_envs:
        raise ValueError("preset.num_envs must divide batch_size * num_minibatches "
                         f"({p.batch_size} * {p.num_minibatches}), got {p.num_envs}")
    if p.max_seconds is not None and not p.max_seconds > 0:
        raise ValueError(f"preset.max_seconds must be > 0 or None, got {p.max_seconds!r}")
    if p.action_distribution not in ACTION_DISTRIBUTIONS:
        raise ValueError(f"preset.action_distribution must be one of {ACTION_DISTRIBUTIONS}, "
                         f"got {p.action_distribution!r}")
    if p.policy_architecture not in POLICY_ARCHITECTURES:
        raise ValueError(f"preset.policy_architecture must be one of {POLICY_ARCHITECTURES}, "
                         f"got {p.policy_architecture!r}")
    if p.policy_architecture != "mlp" and p.action_distribution != "tanh_normal":
        raise ValueError(f"preset.policy_architecture {p.policy_architecture!r} needs "
                         "preset.action_distribution 'tanh_normal'")
    if p.observation_std_min is not None and not (
            isinstance(p.observation_std_min, (int, float))
            and math.isfinite(p.observation_std_min) and p.observation_std_min > 0):
        raise ValueError(f"preset.observation_std_min must be > 0 or None, "
                         f"got {p.observation_std_min!r}")
    if p.prior_noise_std is not None:
        if p.policy_architecture != "prior_residual":
            raise ValueError("preset.prior_noise_std applies only to policy_architecture "
                             f"'prior_residual', got {p.policy_architecture!r}")
        if not (isinstance(p.prior_noise_std, (int, float)) and math.isfinite(p.prior_noise_std)
                and p.prior_noise_std > TANH_MIN_STD):
            raise ValueError(f"preset.prior_noise_std must be > {TANH_MIN_STD} or None, "
                             f"got {p.prior_noise_std!r}")
    if p.learning_rate_schedule not in LR_SCHEDULES:
        raise ValueError(f"preset.learning_rate_schedule must be one of {LR_SCHEDULES}, "
                         f"got {p.learning_rate_schedule!r}")


def load_run_config(run: str | pathlib.Path) -> RunConfig:
    """The :class:`RunConfig` saved in run folder ``run`` (``ValueError`` if absent)."""
    path = pathlib.Path(run) / CONFIG
    if not path.is_file():
        raise ValueError(f"run: {run} has no {CONFIG} (not a run folder)")
    return RunConfig.from_json(json.loads(path.read_text()))


def default_out(config: RunConfig) -> pathlib.Path:
    """``runs/<task>_<freq>hz_<action_mode>_<preset>``."""
    freq = f"{config.env['freq']:g}".replace(".", "p")
    return pathlib.Path("runs") / (f"{config.task}_{freq}hz_{config.env['action_mode']}_"
                                   f"{config.preset_name}")


def resolved_env_config(env) -> dict[str, Any] | None:
    """The environment's whole config (its ``config`` attribute: defaults and
    overrides), as JSON values (tuples become lists); ``None`` if it has none.

    ``config.json`` keeps only the fields a run sets, so this is what says
    which task a run trained on once a default changes."""
    cfg = getattr(env, "config", None)
    return None if cfg is None else json.loads(json.dumps(cfg))


def _check_environment(out: pathlib.Path, env) -> None:
    """On resume: the environment must be the one the run started with
    (``ValueError`` naming the fields whose value changed, e.g. a default)."""
    path = out / ENVIRONMENT
    if not path.is_file():  # run folders written before session 29 have none
        return
    saved, now = json.loads(path.read_text()), resolved_env_config(env)
    if saved != now:
        fields = sorted(k for k in set(saved) | set(now or {})
                        if saved.get(k) != (now or {}).get(k))
        raise ValueError(f"resume: the environment differs from the one the run in {out} "
                         f"started with (fields {fields}; a default changed?)")


def make_env(config: RunConfig):
    """The run's environment through the ``envs`` registry, metrics keys kept.

    brax's ``EvalWrapper`` adds ``metrics["reward"]`` at reset and its scans
    need every step to return the same metrics keys; an environment that
    builds a fresh metrics dict in ``step`` drops it (``TypeError`` in
    ``lax.scan``). :func:`keep_metric_keys` carries such keys over.
    """
    import envs

    return keep_metric_keys(envs.make(config.task, **config.env))


def keep_metric_keys(env):
    """``env`` wrapped so that ``step`` keeps every metrics key of its input state."""
    from brax.envs.base import Wrapper

    class _KeepMetricKeys(Wrapper):
        def step(self, state, action):
            new = self.env.step(state, action)
            return new.replace(metrics={**state.metrics, **new.metrics})

    return _KeepMetricKeys(env)


@dataclasses.dataclass
class TrainResult:
    """What :func:`train` returns: final parameters, the step reached, the run folder."""

    params: Any
    step: int
    out: pathlib.Path
    summary: dict[str, Any]


class _StopTraining(Exception):
    """Raised from brax's ``progress_fn`` once the wall-clock budget is spent."""

    def __init__(self, step: int, params: Any):
        super().__init__(step)
        self.step, self.params = step, params


def _devices(n: int) -> dict[str, Any]:
    devs = jax.local_devices()[:n]
    return {"count": len(devs), "platform": devs[0].platform,
            "kind": getattr(devs[0], "device_kind", str(devs[0]))}


def _scalars(metrics: dict[str, Any]) -> dict[str, float]:
    out = {}
    for key, value in metrics.items():
        arr = np.asarray(value)
        if arr.size == 1 and np.issubdtype(arr.dtype, np.number):
            out[key] = float(arr.reshape(()))
    return out


def _avg_velocity(metrics: dict[str, float]) -> float | None:
    """Mean normalized velocity per step of brax's evaluation (episode sum / length)."""
    if "eval/episode_velocity" not in metrics or "eval/avg_episode_length" not in metrics:
        return None
    return metrics["eval/episode_velocity"] / max(metrics["eval/avg_episode_length"], 1.0)


class _Logger:
    """metrics.jsonl, TensorBoard and a tqdm bar with the live evaluation reward."""

    def __init__(self, out: pathlib.Path, total: int, initial: int, wall_offset: float,
                 progress: bool):
        from tensorboardX import SummaryWriter
        from tqdm import tqdm

        self.out = out
        self.writer = SummaryWriter(str(out / "tb"))
        self.bar = tqdm(total=total, initial=initial, unit="step", unit_scale=True,
                        disable=not progress, dynamic_ncols=True, desc="train")
        self.start = time.time()
        self.wall_offset = wall_offset
        self.last_step = initial

    def wall(self) -> float:
        return self.wall_offset + time.time() - self.start

    def log(self, step: int, metrics: dict[str, Any], segment: int) -> dict[str, float]:
        scalars = _scalars(metrics)
        avg = _avg_velocity(scalars)
        if avg is not None:
            scalars["eval/avg_velocity"] = avg
        row = {"step": int(step), "wall_s": self.wall(), "segment": segment, **scalars}
        with open(self.out / METRICS, "a") as f:
            f.write(json.dumps(row) + "\n")
        for key, value in scalars.items():
            self.writer.add_scalar(key, value, int(step))
        self.writer.flush()
        self.bar.update(max(int(step) - self.last_step, 0))
        self.last_step = max(self.last_step, int(step))
        post = {"reward": f"{scalars.get('eval/episode_reward', float('nan')):.2f}"}
        if avg is not None:
            post["avg_vel"] = f"{avg:.3f}"
        self.bar.set_postfix(post, refresh=True)
        return row

    def close(self) -> None:
        self.bar.close()
        self.writer.close()


def _read_summary(out: pathlib.Path) -> dict[str, Any]:
    path = out / SUMMARY
    return json.loads(path.read_text()) if path.is_file() else {"segments": []}


def train(config: RunConfig, out: str | pathlib.Path, *, resume: bool = False,
          env_factory: Callable[[RunConfig], Any] = make_env,
          progress: bool = True, max_devices: int | None = None) -> TrainResult:
    """Train ``config`` into run folder ``out`` (resuming from its last checkpoint).

    Without ``resume`` the folder must not hold a run already (``ValueError``:
    nothing is overwritten). ``config.init_from`` (warm start, e.g. a 240 Hz
    run from a 20 Hz policy): the run starts at step 0 with the policy and
    observation statistics of that checkpoint and a fresh value network; a
    checkpoint of another architecture or observation size is a ``ValueError``.
    With ``resume`` the folder's ``config.json`` must equal ``config`` and a
    complete, verified checkpoint must exist (``checkpoints.CheckpointError``
    otherwise, before anything is written);
    training continues from its parameters and step up to the same total.
    ``max_devices`` limits the local devices used (default: all of them).
    """
    from brax.training.agents.ppo import checkpoint as ppo_checkpoint
    from brax.training.agents.ppo import train as ppo

    from train import networks as train_networks
    from train.compat import install_committed_evaluator, install_device_put_replicated

    out = pathlib.Path(out).resolve()
    ckpt_root = out / "checkpoints"
    start_step, restore = 0, None
    if resume:
        saved = load_run_config(out)
        if saved.to_json() != config.to_json():
            diff = _config_diff(saved.to_json(), config.to_json())
            raise ValueError(f"resume: the run in {out} has a different config ({diff})")
        restore, manifest = checkpoints.load(checkpoints.latest(ckpt_root))
        start_step = manifest["step"]
    elif (out / CONFIG).exists() or ckpt_root.exists():
        raise ValueError(f"out: {out} already holds a run; pass --resume or another --out")
    elif config.init_from is not None:
        try:
            restore, _ = checkpoints.load(config.init_from)
        except checkpoints.CheckpointError as exc:
            raise ValueError(f"init_from: {exc}") from exc

    env = env_factory(config)
    if resume:
        _check_environment(out, env)
    episode_length = int(env.episode_length)
    kwargs = ppo_kwargs(config.preset, config.env["freq"], episode_length)
    n_dev = jax.local_device_count()
    if max_devices is not None:
        if not 1 <= max_devices <= n_dev:
            raise ValueError(f"max_devices must lie in [1, {n_dev}], got {max_devices!r}")
        n_dev = max_devices
    if kwargs["num_envs"] % n_dev:
        raise ValueError(f"preset.num_envs ({kwargs['num_envs']}) must divide by the "
                         f"{n_dev} local devices")
    net_kwargs = {**network_kwargs(config.preset),
                  **train_networks.prior_kwargs(config.preset.policy_architecture, env)}
    network_factory = functools.partial(train_networks.make_ppo_networks, **net_kwargs)
    net_config = ppo_checkpoint.network_config(
        observation_size=env.observation_size, action_size=env.action_size,
        normalize_observations=config.preset.normalize_observations,
        network_factory=network_factory)
    if config.init_from is not None and not resume:  # before anything is written
        _check_warm_start(restore, network_factory, env.observation_size, env.action_size,
                          config.init_from)
    total = kwargs["num_timesteps"]
    remaining = total - start_step
    out.mkdir(parents=True, exist_ok=True)
    if not resume:
        (out / CONFIG).write_text(json.dumps(config.to_json(), indent=1, sort_keys=True))
        resolved = resolved_env_config(env)
        if resolved is not None:
            (out / ENVIRONMENT).write_text(json.dumps(resolved, indent=1, sort_keys=True))
    summary = _read_summary(out)
    segment = len(summary["segments"])
    wall_before = 0.0
    if resume:
        # Time up to the checkpoint counts; work after it was lost with the process.
        wall_before = float(manifest["meta"].get("wall_s", 0.0))
        segment = max(segment, int(manifest["meta"].get("segment", -1)) + 1)
    logger = _Logger(out, total, start_step, wall_before, progress)

    eval_every = total / (config.preset.num_evals - 1)
    num_evals = max(math.ceil(remaining / eval_every - 1e-9), 1) + 1
    kwargs.update(num_timesteps=max(remaining, 0), num_evals=num_evals)
    budget = config.preset.max_seconds
    last = {"step": start_step, "params": restore}

    def policy_params_fn(step, make_policy, params):
        del make_policy
        if step == 0:
            return  # the initial (or restored) parameters are not a new checkpoint
        global_step = start_step + int(step)
        checkpoints.save(ckpt_root, global_step, params, net_config,
                         meta={"wall_s": logger.wall(), "segment": segment})
        last.update(step=global_step, params=params)

    def progress_fn(step, metrics):
        # brax calls this after the evaluation of the parameters just saved by
        # policy_params_fn: stopping here keeps that evaluation in metrics.jsonl
        # (the learning curve's last point and the convergence's final value).
        global_step = start_step + int(step)
        logger.log(global_step, metrics, segment)
        if (budget is not None and step > 0 and logger.wall() > budget
                and global_step < total):
            raise _StopTraining(last["step"], last["params"])

    install_device_put_replicated()
    install_committed_evaluator()
    seg_start = time.time()
    stopped_early = False
    try:
        if remaining > 0:
            _, params, _ = ppo.train(
                environment=env, network_factory=network_factory,
                progress_fn=progress_fn, policy_params_fn=policy_params_fn,
                restore_params=restore, max_devices_per_host=n_dev,
                # A warm start keeps the policy and the observation statistics
                # only: the value of a state depends on the frequency (discount
                # per step, rewards per second), so it starts afresh.
                restore_value_fn=resume or config.init_from is None, **kwargs)
            final_step = last["step"]
        else:
            params, final_step = restore, start_step
    except _StopTraining as stop:
        params, final_step, stopped_early = stop.params, stop.step, True
    finally:
        logger.close()
    seg = {"wall_s": time.time() - seg_start, "from_step": start_step, "to_step": final_step,
           "devices": _devices(n_dev), "resumed": resume, "stopped_early": stopped_early,
           "jax": jax.__version__}
    summary["segments"].append(seg)
    final = checkpoints.save(out / "final", final_step, params, net_config,
                             meta={"wall_s": wall_before + seg["wall_s"]})
    summary.update(total_steps=total, final_step=final_step, final=str(final.relative_to(out)),
                   wall_s=wall_before + seg["wall_s"], episode_length=episode_length,
                   stopped_early=stopped_early)
    (out / SUMMARY).write_text(json.dumps(summary, indent=1, sort_keys=True))
    return TrainResult(params=params, step=final_step, out=out, summary=summary)


def _check_warm_start(params, network_factory, observation_size, action_size,
                      source: str) -> None:
    """``ValueError`` naming ``init_from`` unless the checkpoint's policy and
    observation statistics have this run's tree structure and shapes."""
    from brax.training.acme import running_statistics

    nets = network_factory(observation_size, action_size,
                           preprocess_observations_fn=running_statistics.normalize)
    expected = nets.policy_network.init(jax.random.PRNGKey(0))

    def layout(tree):
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        return treedef, [np.shape(leaf) for leaf in leaves]

    mean_shape = np.shape(getattr(params[0], "mean", None))
    if layout(params[1]) != layout(expected) or mean_shape != (observation_size,):
        raise ValueError(f"init_from: the policy in {source} does not fit this run (another "
                         "policy architecture, size or observation; observation statistics of "
                         f"shape {mean_shape}, this run observes {observation_size})")


def _config_diff(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> str:
    diffs = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            sub = _config_diff(va, vb, f"{prefix}{key}.")
            if sub:
                diffs.append(sub)
        elif va != vb:
            diffs.append(f"{prefix}{key}: saved {va!r}, given {vb!r}")
    return "; ".join(diffs)
