"""Evaluate a run: ``python -m train.evaluate RUN --episodes 1000``.

Writes ``RUN/evaluation.json`` and ``RUN/evaluation.md`` with

* Table I (the paper's metrics, over ``--episodes`` episodes of the trained,
  deterministic policy): average normalized velocity (mean over episodes of
  the episode's mean of ``metrics['velocity']``), violation rate (fraction of
  episodes in which at least one interval violated a limit in continuous time,
  ``metrics['violation']``), maximum normalized position and velocity
  (``metrics['max_pos']``, ``metrics['max_vel']``: mean over episodes of the
  episode's maximum, and the maximum over all episodes);
* Table II: the average velocity of a random policy (actions uniform in
  [-1, 1]), of the trained policy and of a computed reference ("optimal"):
  the cruise rule through the safe ranges (:mod:`train.reference`) from the
  environment's reset states, with its limits and decision step;
  and the trajectories until convergence read from ``metrics.jsonl``
  (:func:`convergence`);
* Table III (ball on plate only, when the run's task reports them): the
  fraction of episodes that end in success and the rates of the balancing and
  tracking errors, from the metrics named in :data:`TABLE3_METRICS`, for the
  trained policy, random actions and the paper's "no adaptations" baseline
  (the reference followed, the ball ignored:
  :func:`envs.ball_on_plate.no_adaptations_policy`), and holding still
  (:func:`envs.ball_on_plate.hold_still_policy`: a task this passes needs
  no balancing) and holding the plate level while turning with the reference
  (:func:`envs.ball_on_plate.level_plate_policy`).

``env_resolved`` in the result is the environment's whole config, defaults
included (``env`` holds the run's overrides only): what was evaluated even
after a default changes.

``--env '{"init_pos_fraction": 0.5}' --tag starts`` evaluates with changed
environment fields (here: episodes from varied starts; the default, rest at
zero, repeats one episode for a deterministic policy) into
``RUN/evaluation_starts.json`` and ``.md``.

An independent continuous-time check re-integrates every episode's
acceleration setpoints with :func:`jaxsafe.trajectory_violations` and reports
the worst violation (fraction of the span) next to the environment's flag.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import pathlib
import string
import sys
import time
from collections.abc import Callable
from typing import Any

if __name__ == "__main__":  # the command line only: before jax is imported
    from jaxsafe.xla_flags import add_cpu_fusion_flag

    add_cpu_fusion_flag()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from train import checkpoints  # noqa: E402
from train.presets import network_kwargs  # noqa: E402
from train.runner import (  # noqa: E402
    METRICS,
    SUMMARY,
    RunConfig,
    load_run_config,
    make_env,
    resolved_env_config,
)

__all__ = ["load_policy", "episode_metrics", "episode_metrics_of", "convergence", "evaluate",
           "provenance", "first_reaching", "optimal_reference", "TABLE3_METRICS",
           "CONVERGENCE_FRACTION"]

# Table II's convergence point: the reward gain first reaches this fraction of
# its final value (the paper's definition).
CONVERGENCE_FRACTION = 0.98

# Ball on plate (Table III): the per-step flags of a first failure (envs.ball_on_plate);
# an episode failed that way if the flag's maximum over the episode is > 0, and it
# succeeded if neither did.
TABLE3_METRICS = {"balancing_error": "balancing_failed", "tracking_error": "tracking_failed"}

Policy = Callable[[jax.Array, jnp.ndarray], jnp.ndarray]


def load_policy(folder: str | pathlib.Path, config: RunConfig, env,
                deterministic: bool = True) -> tuple[Policy, dict]:
    """``(policy(key, obs) -> action, manifest)`` from a verified checkpoint folder.

    ``env``: the run's environment (its sizes, and its prior action for a
    ``"prior_residual"`` policy).

    The network is rebuilt from the run's preset (layer widths, observation
    normalization): brax 0.14.2's own ``load_config`` fails on the
    ``ppo_network_config.json`` it writes for default networks (a ``null``
    kernel initializer raises ``KeyError``).
    """
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    from train import networks as train_networks

    params, manifest = checkpoints.load(folder)
    normalize = (running_statistics.normalize if config.preset.normalize_observations
                 else (lambda x, y: x))
    arch = config.preset.policy_architecture
    network = train_networks.make_ppo_networks(env.observation_size, env.action_size,
                                               preprocess_observations_fn=normalize,
                                               **network_kwargs(config.preset),
                                               **train_networks.prior_kwargs(arch, env))
    make_policy = ppo_networks.make_inference_fn(network)
    act = functools.partial(_act, make_policy, deterministic)
    # The parameters are the Partial's leaves: the rollouts below take them as
    # arguments, not as constants of their program, so evaluations of other
    # checkpoints of one network compile the same program (a hit in JAX's
    # persistent cache) instead of one program each.
    return jax.tree_util.Partial(act, params), manifest


def _act(make_policy, deterministic: bool, params, key, obs):
    """The action of brax's inference function with these parameters."""
    return make_policy(params, deterministic=deterministic)(obs, key)[0]


def random_policy(action_size: int) -> Policy:
    """Actions uniform in [-1, 1]."""
    return lambda key, obs: jax.random.uniform(key, (obs.shape[0], action_size), obs.dtype,
                                               -1.0, 1.0)


def _rollout(env, policy: Policy, key: jax.Array, num_envs: int):
    """Per-episode reductions of every metric and the setpoints, one compiled scan."""
    steps = int(env.episode_length)
    reset_key, run_key = jax.random.split(key)
    first = jax.vmap(env.reset)(jax.random.split(reset_key, num_envs))
    step = jax.vmap(env.step)
    zeros = {k: jnp.zeros(v.shape, jnp.float32) for k, v in first.metrics.items()}
    init = (first, zeros, {k: jnp.full(v.shape, -jnp.inf, jnp.float32) for k, v in zeros.items()},
            jnp.zeros(first.reward.shape, jnp.float32))

    def body(carry, k):
        state, total, peak, ret = carry
        state = step(state, policy(k, state.obs))
        m = {k_: v.astype(jnp.float32) for k_, v in state.metrics.items()}
        total = {k_: total[k_] + m[k_] for k_ in total}
        peak = {k_: jnp.maximum(peak[k_], m[k_]) for k_ in peak}
        acc = _setpoint_acc(state)
        return (state, total, peak, ret + state.reward), acc

    (last, total, peak, ret), acc = jax.lax.scan(body, init, jax.random.split(run_key, steps))
    return first, last, total, peak, ret, acc


def _setpoint_acc(state):
    sp = getattr(state.pipeline_state, "setpoint", None)
    return None if sp is None else sp.acc


def _independent_violation(env, first, acc) -> np.ndarray | None:
    """Worst continuous-time violation per episode (fraction of span), re-integrated."""
    import jaxsafe as js

    sp = getattr(first.pipeline_state, "setpoint", None)
    if sp is None or acc is None or not hasattr(env, "limits"):
        return None
    v = js.trajectory_violations(env.limits, jnp.float32(env.dt), sp.pos, sp.vel, sp.acc, acc)
    worst = jnp.maximum(jnp.maximum(v.pos, v.vel), jnp.maximum(v.acc, v.jerk))
    return np.asarray(jnp.max(worst, axis=-1))


# Episodes per compiled rollout. MJX environments use fewer: on the 2-core CPU
# (jax 0.10.2) a rollout of 1000 ball-on-plate environments deadlocked in
# XLA's runtime twice (every thread waiting, no progress for minutes), while
# 250 ran 500 episodes in 101 s. Kinematic environments keep 1000: the batch
# layout changes float32 rounding, and their committed evaluations used 1000.
CHUNK = 1000
MJX_CHUNK = 250


def episode_metrics(env, policy: Policy, episodes: int, seed: int = 0,
                    chunk: int | None = None) -> dict[str, np.ndarray]:
    """Per-episode values ``(episodes,)``: ``velocity`` (mean per step), ``violation``
    (1 if any step violated), ``max_pos``, ``max_vel``, ``return``, ``ct_violation``
    (re-integrated worst violation, if the env exposes its setpoints), ``<m>_last`` /
    ``<m>_max`` for every other metric. ``chunk``: episodes per compiled rollout
    (default :data:`CHUNK`, :data:`MJX_CHUNK` for an environment on the mjx backend)."""
    return episode_metrics_of(env, [policy], episodes, seed, chunk)[0]


def episode_metrics_of(env, policies: list[Policy], episodes: int, seed: int = 0,
                       chunk: int | None = None) -> list[dict[str, np.ndarray]]:
    """:func:`episode_metrics` of each policy, from one compiled rollout.

    The policies are the branches of a ``lax.switch`` on an index passed at run
    time, so the environment's step (its safe ranges, or MJX's physics) is
    compiled once for all of them instead of once each (16 s and 18.5 s for a
    trained and a random policy of the test suite's tiny run, 2-core CPU).
    Only the selected branch runs. Every policy sees the same episodes (the
    same keys)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    if not policies:
        raise ValueError("policies must name at least one policy")
    if chunk is None:
        chunk = MJX_CHUNK if getattr(env, "backend", None) == "mjx" else CHUNK

    # Policies travel as arguments (pytrees: a jax.tree_util.Partial's bound
    # arguments, such as load_policy's parameters, are its leaves).
    policies = [p if isinstance(p, jax.tree_util.Partial) else jax.tree_util.Partial(p)
                for p in policies]

    def act(policies, key, obs, index):
        if len(policies) == 1:  # no switch: the program of a single policy
            return policies[0](key, obs)
        return jax.lax.switch(index, policies, key, obs)

    run = jax.jit(lambda policies, key, n, index: _rollout(
        env, lambda k, o: act(policies, k, o, index), key, n), static_argnums=2)
    return [_episode_metrics(env, lambda key, n, i=i: run(policies, key, n, jnp.int32(i)),
                             episodes, seed, chunk) for i in range(len(policies))]


def _episode_metrics(env, run, episodes: int, seed: int, chunk: int) -> dict[str, np.ndarray]:
    """One policy's per-episode values; ``run(key, n)``: its compiled rollout."""
    steps = int(env.episode_length)
    parts: list[dict[str, np.ndarray]] = []
    key = jax.random.PRNGKey(seed)
    done = 0
    while done < episodes:
        n = min(chunk, episodes - done)
        key, sub = jax.random.split(key)
        first, last, total, peak, ret, acc = run(sub, n)
        part = {"velocity": np.asarray(total["velocity"]) / steps,
                "violation": (np.asarray(total["violation"]) > 0).astype(np.float64),
                "max_pos": np.asarray(peak["max_pos"]), "max_vel": np.asarray(peak["max_vel"]),
                "return": np.asarray(ret)}
        for name in total:
            if name not in ("velocity", "violation", "max_pos", "max_vel"):
                part[f"{name}_last"] = np.asarray(last.metrics[name], np.float64)
                part[f"{name}_max"] = np.asarray(peak[name])
                part[f"{name}_mean"] = np.asarray(total[name]) / steps
        ct = _independent_violation(env, first, acc)
        if ct is not None:
            part["ct_violation"] = ct
        parts.append(part)
        done += n
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def optimal_reference(env, episodes: int, seed: int = 0) -> dict[str, Any]:
    """Table II's computed optimum: :func:`train.reference.reference_episode` from the
    environment's reset states (``episodes`` of them), with its limits and step."""
    from train.reference import reference_episode

    first = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(seed), episodes))
    sp = getattr(first.pipeline_state, "setpoint", None)
    pos0 = (jnp.zeros((episodes, env.action_size), jnp.float32) if sp is None
            else jnp.asarray(sp.pos, jnp.float32))
    steps = int(env.episode_length)
    ref = jax.jit(lambda p: reference_episode(env.limits, jnp.float32(env.dt), steps, p))(pos0)
    return {"episodes": episodes, "avg_velocity": float(jnp.mean(ref.avg_velocity)),
            "ct_violation_max": float(jnp.max(ref.worst_violation)),
            "policy": "cruise rule through the safe ranges (train/reference.py)"}


def _read_metrics(run: pathlib.Path) -> list[dict[str, Any]]:
    path = run / METRICS
    if not path.is_file():
        return []
    rows: dict[int, dict] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            row = json.loads(line)
            rows[int(row["step"])] = row  # a resumed segment re-logs its start: keep the last
    return [rows[s] for s in sorted(rows)]


def convergence(rows: list[dict[str, Any]], key: str = "eval/episode_reward",
                fraction: float = CONVERGENCE_FRACTION) -> dict[str, Any] | None:
    """The first logged step at which ``reward - reward(0)`` reaches ``fraction`` of its
    final value; ``None`` if there is no gain. Returns step, wall time, reward."""
    rows = [r for r in rows if key in r]
    if len(rows) < 2:
        return None
    r0, rf = rows[0][key], rows[-1][key]
    gain = rf - r0
    if not gain > 0:
        return None
    for row in rows:
        if row[key] - r0 >= fraction * gain:
            return {"step": int(row["step"]), "wall_s": float(row["wall_s"]),
                    "reward": float(row[key]), "initial_reward": float(r0),
                    "final_reward": float(rf)}
    return None  # unreachable: the last row reaches it


def first_reaching(rows: list[dict[str, Any]], threshold: float,
                   key: str = "eval/avg_velocity") -> dict[str, Any] | None:
    """The first logged evaluation with ``row[key] >= threshold`` (step, wall time)."""
    for row in rows:
        if row.get(key, -np.inf) >= threshold:
            return {"step": int(row["step"]), "wall_s": float(row["wall_s"]),
                    "value": float(row[key])}
    return None


def _summaries(values: dict[str, np.ndarray]) -> dict[str, Any]:
    out = {"episodes": int(values["velocity"].shape[0]),
           "avg_velocity": float(values["velocity"].mean()),
           "violation_rate": float(values["violation"].mean()),
           "max_pos_mean": float(values["max_pos"].mean()),
           "max_pos_max": float(values["max_pos"].max()),
           "max_vel_mean": float(values["max_vel"].mean()),
           "max_vel_max": float(values["max_vel"].max()),
           "return": float(values["return"].mean())}
    if "ct_violation" in values:
        out["ct_violation_max"] = float(values["ct_violation"].max())
    flags = {name: values.get(f"{metric}_max") for name, metric in TABLE3_METRICS.items()}
    if all(f is not None for f in flags.values()):
        failed = np.zeros(out["episodes"], bool)
        for name, flag in flags.items():
            out[f"{name}_rate"] = float((flag > 0).mean())
            failed |= flag > 0
        out["success_rate"] = float((~failed).mean())
    return out


_TAG_CHARS = frozenset(string.ascii_letters + string.digits + "_-")  # safe in a file name


def evaluation_name(tag: str | None) -> str:
    """File stem of an evaluation: ``evaluation`` or ``evaluation_TAG``."""
    return "evaluation" if tag is None else f"evaluation_{tag}"


def provenance(run: pathlib.Path, checkpoint: str | pathlib.Path
               ) -> tuple[pathlib.Path, str | None]:
    """``(trained_by, init_from)``: the run folder whose training produced
    ``checkpoint`` (``run`` itself for its own checkpoints and final
    parameters; for a checkpoint of another run, e.g. a 20 Hz policy
    evaluated at 240 Hz, that run, whose wall-clock and devices then count and
    whose learning curve is not ``run``'s), and that run's warm start."""
    owner = checkpoints.run_folder(pathlib.Path(checkpoint).resolve())
    trained_by = run if owner == pathlib.Path(run).resolve() else owner
    config = trained_by / "config.json"
    return trained_by, load_run_config(trained_by).init_from if config.is_file() else None


def evaluate(run: str | pathlib.Path, episodes: int = 1000, seed: int = 0,
             checkpoint: str | pathlib.Path | None = None,
             env_factory: Callable[[RunConfig], Any] = make_env,
             references: bool = True, env_overrides: dict[str, Any] | None = None,
             tag: str | None = None) -> dict[str, Any]:
    """Evaluate run folder ``run``; write and return ``evaluation.json``'s content.

    ``env_overrides`` changes environment fields for the evaluation only (for
    example ``{"init_pos_fraction": 0.5}``: episodes from varied starts
    instead of rest at zero, where a deterministic policy repeats one
    episode). It needs a ``tag``: the result goes to ``evaluation_TAG.json``
    and ``.md``, and the run's own ``evaluation.json`` is left as it is.
    """
    run = pathlib.Path(run)
    if tag is not None and (not tag or not set(tag) <= _TAG_CHARS):
        raise ValueError(f"tag must be letters, digits, '_' or '-', got {tag!r}")
    if env_overrides and tag is None:
        raise ValueError("env_overrides need a tag (evaluation_TAG.json): evaluation.json "
                         "is the run's own environment")
    config = load_run_config(run)
    if env_overrides:
        for field in ("freq", "action_mode"):
            if field in env_overrides:
                raise ValueError(f"env_overrides: {field} is the policy's own (trained at "
                                 f"{config.env.get(field)!r}); it cannot be changed")
        config = dataclasses.replace(config, env={**config.env, **env_overrides})
    if checkpoint is None:
        finals = checkpoints.complete_checkpoints(run / "final")
        if not finals:
            raise checkpoints.CheckpointError(f"run {run} has no final parameters "
                                              "(training did not finish; resume it)")
        checkpoint = finals[-1]
    env = env_factory(config)
    policy, manifest = load_policy(checkpoint, config, env)
    t0 = time.time()
    result: dict[str, Any] = {"run": str(run), "task": config.task, "env": config.env,
                              "env_resolved": resolved_env_config(env),
                              "tag": tag, "env_overrides": dict(env_overrides or {}),
                              "preset": config.preset_name, "checkpoint": str(checkpoint),
                              "step": manifest["step"], "seed": seed,
                              "episode_length": int(env.episode_length)}
    policies = {"trained": policy}
    if references:
        policies["random"] = random_policy(env.action_size)
        if config.task.startswith("ball_on_plate"):
            from envs.ball_on_plate import (
                hold_still_policy,
                level_plate_policy,
                no_adaptations_policy,
            )

            policies["no_adaptations"] = no_adaptations_policy(env)
            policies["hold_still"] = hold_still_policy(env)
            policies["level_plate"] = level_plate_policy(env)
    for name, values in zip(policies, episode_metrics_of(env, list(policies.values()),
                                                          episodes, seed)):
        result[name] = _summaries(values)
    if references and config.task == "velocity_max":
        # The reference is deterministic: with rest-at-zero resets every
        # episode is the same, so a few cover random resets too.
        result["optimal"] = optimal_reference(env, min(episodes, 100), seed)
    trained_by, result["init_from"] = provenance(run, checkpoint)
    result["trained_by"] = str(trained_by)
    own = trained_by == run
    rows = _read_metrics(run) if own else []
    conv = convergence(rows)
    if conv is not None:
        conv["trajectories"] = conv["step"] / result["episode_length"]
    result["convergence"] = conv
    result["eval_interval_steps"] = (int(rows[1]["step"] - rows[0]["step"])
                                     if len(rows) > 1 else None)
    result["first_avg_velocity_0.90"] = first_reaching(rows, 0.90)
    summary_path = trained_by / SUMMARY
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        result["train_wall_s"] = summary.get("wall_s")
        result["train_devices"] = summary["segments"][-1]["devices"] if summary.get(
            "segments") else None
    result["eval_wall_s"] = time.time() - t0
    stem = evaluation_name(tag)
    (run / f"{stem}.json").write_text(json.dumps(result, indent=1, sort_keys=True))
    (run / f"{stem}.md").write_text(markdown(result))
    return result


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def _num(x: float | None, fmt: str = ".3f") -> str:
    return "-" if x is None else format(x, fmt)


def markdown(r: dict[str, Any]) -> str:
    """The evaluation as markdown tables (Table I, II and III where it applies)."""
    t = r["trained"]
    lines = [f"# Evaluation of {r['run']}", "",
             f"Task `{r['task']}`, env {json.dumps(r['env'], sort_keys=True)}, preset "
             f"`{r['preset']}`, checkpoint step {r['step']}, {t['episodes']} episodes of "
             f"{r['episode_length']} steps (seed {r['seed']})."
             + (f" Environment changed for this evaluation: "
                f"{json.dumps(r['env_overrides'], sort_keys=True)}."
                if r.get("env_overrides") else "")
             + (f" Policy trained by {r['trained_by']}." if r.get("trained_by")
                and r["trained_by"] != str(pathlib.Path(r["run"])) else "")
             + (f" Warm start from {r['init_from']}." if r.get("init_from") else ""), "",
             "## Table I", "",
             "| avg velocity | violation rate | max pos (mean / max) | max vel (mean / max) |"
             " ct check: worst violation |", "|---|---|---|---|---|",
             f"| {_num(t['avg_velocity'])} | {_pct(t['violation_rate'])} | "
             f"{_num(t['max_pos_mean'])} / {_num(t['max_pos_max'])} | "
             f"{_num(t['max_vel_mean'])} / {_num(t['max_vel_max'])} | "
             f"{_num(t.get('ct_violation_max'), '.2e')} |", ""]
    if "random" in r and r["task"] == "velocity_max":
        conv = r.get("convergence") or {}
        opt = r.get("optimal", {})
        lines += ["## Table II", "",
                  "| random | trained | optimal (computed) | trajectories until convergence |",
                  "|---|---|---|---|",
                  f"| {_num(r['random']['avg_velocity'])} | {_num(t['avg_velocity'])} | "
                  f"{_num(opt.get('avg_velocity'))} | {_num(conv.get('trajectories'), '.0f')} |",
                  "", f"Evaluation interval during training: {r.get('eval_interval_steps')} "
                  "steps (convergence resolution)."]
        first = r.get("first_avg_velocity_0.90")
        # Only safe mode: a penalty-mode policy exceeds the velocity limits
        # (normalized velocity above 1), so its average says nothing of speed.
        if first and r.get("env", {}).get("action_mode", "safe") == "safe":
            lines.append(f"First evaluation with average velocity >= 0.90: step "
                         f"{first['step']}, {first['wall_s']:.0f} s of wall-clock.")
        lines.append("")
    if "success_rate" in t:
        names = ["success", *TABLE3_METRICS]
        lines += ["## Table III", "", "| policy | " + " | ".join(names) + " |",
                  "|---|" + "---|" * len(names)]
        for key in ("trained", "random", "no_adaptations", "hold_still", "level_plate"):
            if key in r and "success_rate" in r[key]:
                lines.append(f"| {key.replace('_', ' ')} | "
                             + " | ".join(_pct(r[key][f"{n}_rate"]) for n in names) + " |")
        lines.append("")
    if r.get("train_wall_s") is not None:
        lines.append(f"Training wall-clock {r['train_wall_s']:.0f} s on {r['train_devices']}.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m train.evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="run folder (written by python -m train)")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint", default=None, help="a checkpoint folder (default: final)")
    p.add_argument("--no-references", action="store_true",
                   help="skip the random and optimal references")
    p.add_argument("--env", default=None,
                   help='environment fields changed for this evaluation, as JSON, e.g. '
                        '\'{"init_pos_fraction": 0.5}\' (needs --tag)')
    p.add_argument("--tag", default=None, help="write evaluation_TAG.json / .md")
    args = p.parse_args(argv)
    try:
        overrides = json.loads(args.env) if args.env else None
        if overrides is not None and not isinstance(overrides, dict):
            raise ValueError(f"--env must be a JSON object, got {args.env!r}")
        result = evaluate(args.run, args.episodes, args.seed, args.checkpoint,
                          references=not args.no_references, env_overrides=overrides,
                          tag=args.tag)
    except json.JSONDecodeError as exc:
        print(f"error: --env is not valid JSON: {exc}", file=sys.stderr)
        return 2
    except (ValueError, checkpoints.CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
