"""Ball on plate's policy-free baselines, per task: does a success need balancing?

``python benchmarks/bop_baselines.py [--episodes 1000] [--freqs 20,2.5]
[--tasks default,before_s29] [--variants in_place,on_plate] [--noise 0.003,0.01]
[--tag cpu]``

For every variant, frequency and task (``default``: the environment's
defaults; ``before_s29``: reference amplitude 0.1 rad on every joint and a
tracking tolerance of 0.25 rad, the defaults until session 29),
``--episodes`` episodes (safe mode, MJX physics) of

* ``no adaptations`` (:func:`envs.ball_on_plate.no_adaptations_policy`, the
  paper's baseline): the reference followed, the ball ignored;
* ``hold still`` (:func:`envs.ball_on_plate.hold_still_policy`): the arm kept
  at the home pose, where the plate is level;
* ``level plate`` (:func:`envs.ball_on_plate.level_plate_policy`): the
  reference on the turning joints 1 and 7, the tilting joints held at the
  home pose;
* with ``--noise``, ``level plate, noise s`` for each std ``s``: the level
  plate's action perturbed as a tanh-normal policy explores around it
  (``tanh(atanh(a) + s n)``, ``n`` standard normal per joint and step): what a
  ``"prior_residual"`` policy with that level-plate prior and std ``s``
  (config ``prior``, preset ``prior_noise_std``) collects before it learns.

A task in which one of these succeeds does not test balancing: a trained
policy's success rate there says nothing. Also printed, without physics:
the share of episodes whose reference needs no tilting joint to leave the
tolerance to hold the plate level (``levelable``: the plate's tilt is linear
in the joints near the home pose, ``TILT_JACOBIAN_STEP``). At 2.5 Hz the
episode lasts 6 s (5 s is not a whole number of 0.4 s steps). Prints a
table and writes ``benchmarks/results/bop_baselines_<tag>.json`` and ``.md``
with the machine.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from throughput import machine  # noqa: E402

jax.config.update("jax_enable_x64", False)  # environments run in float32

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
from envs import ball_on_plate as bop  # noqa: E402
from train.evaluate import episode_metrics_of  # noqa: E402
from train.networks import PRIOR_CLIP  # noqa: E402

RESULTS = HERE / "results"
POLICIES = {"no adaptations": bop.no_adaptations_policy, "hold still": bop.hold_still_policy,
            "level plate": bop.level_plate_policy}
TASKS = {"default": {},
         "before_s29": {"reference_amplitude": 0.1, "tracking_tolerance": 0.25}}
# Central differences of the plate normal at the home pose (rad): the tilt is
# smooth there, and 1e-6 rad leaves a truncation error of order 1e-12.
TILT_JACOBIAN_STEP = 1e-6
# Tilt (rad) still counted as level: the float32 reference positions round at
# about 1e-8 rad, and 1e-6 rad of tilt moves a ball by under 1e-5 m in 5 s.
LEVEL_SLACK = 1e-6
LEVELABLE_EPISODES = 2000  # references drawn for the levelable share (std <= 1.1%)


def noisy(policy, std: float):
    """``policy`` explored as a tanh-normal policy of std ``std`` around it
    (before the squash; the action clipped into ``+-PRIOR_CLIP`` first, as
    the prior_residual policy does)."""

    def explore(key, obs):
        a = jnp.clip(policy(key, obs), -PRIOR_CLIP, PRIOR_CLIP)
        return jnp.tanh(jnp.arctanh(a) + std * jax.random.normal(key, a.shape, a.dtype))

    return explore


def episode_seconds(freq: float) -> float:
    """5 s (the paper's episodes) where that is a whole number of steps, else 6 s."""
    steps = 5.0 * freq
    return 5.0 if abs(steps - round(steps)) < 1e-9 else 6.0


def tilt_jacobian() -> np.ndarray:
    """``(2, 7)``: d(plate normal's world x, y) / d(joint) at the home pose."""
    model = mujoco.MjModel.from_xml_string(bop.model_xml())
    data = mujoco.MjData(model)
    flange = model.body("flange").id
    home = np.asarray(bop.HOME_QPOS)

    def normal(q):
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        return data.xmat[flange].reshape(3, 3)[:2, 2].copy()

    h = TILT_JACOBIAN_STEP
    return np.stack([(normal(home + h * e) - normal(home - h * e)) / (2 * h)
                     for e in np.eye(7)], axis=1)


def levelable_share(env, jac: np.ndarray, episodes: int = LEVELABLE_EPISODES) -> float:
    """Share of reset references for which, at every decision step, setpoints
    within the tracking tolerance of the reference hold the plate level (tilt
    linear in the joints). Each tilt component is the dot product of its row
    with the joints, so the smallest reachable one is ``max(0, |row . dq| -
    tol sum |row|)``; the rows' joints (pitch 2, 4, 6; roll 3, 5) are disjoint,
    so both reach their smallest at once."""
    rows = np.abs(jac) > 1e-9
    if (rows[0] & rows[1]).any():
        raise RuntimeError("the tilt's two rows share a joint: the levelable test needs an LP")
    keys = jax.random.split(jax.random.PRNGKey(0), episodes)
    t = np.arange(1, env.episode_length + 1) * env.dt
    home = np.asarray(bop.HOME_QPOS)
    ok = 0
    for key in keys:
        ref = bop.sample_reference(key, env.reference_amplitude, env.reference_freq)
        dq = np.asarray(bop.reference_state(ref, t[:, None])[0], np.float64) - home
        need = np.abs(dq @ jac.T) - env.tracking_tolerance * np.abs(jac).sum(axis=1)
        ok += bool((need <= LEVEL_SLACK).all())
    return ok / episodes


def outcomes(variant: str, freq: float, task: dict, episodes: int, noise: tuple[float, ...] = (),
             seed: int = 0) -> tuple[dict[str, dict], object]:
    """Per baseline (and noisy level plate, one per std in ``noise``): Table
    III's rates and the largest reference deviation (rad); and the environment."""
    env = envs.make("ball_on_plate", variant=variant, freq=freq,
                    episode_seconds=episode_seconds(freq), **task)
    policies = {name: make(env) for name, make in POLICIES.items()}
    for std in noise:
        policies[f"level plate, noise {std:g}"] = noisy(policies["level plate"], std)
    values = episode_metrics_of(env, list(policies.values()), episodes, seed)
    out = {}
    for name, v in zip(policies, values):
        # episode_outcome reads (steps, episodes); an episode's worst step decides.
        rates = bop.episode_outcome({"tracking_failed": v["tracking_failed_max"][None],
                                     "balancing_failed": v["balancing_failed_max"][None]})
        out[name] = {**rates, "max_reference_deviation": float(v["reference_deviation_max"].max()),
                     "violation_rate": float(v["violation"].mean())}
    return out, env


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--freqs", default="20,2.5")
    p.add_argument("--tasks", default="default,before_s29", help=f"of {sorted(TASKS)}")
    p.add_argument("--variants", default="in_place,on_plate")
    p.add_argument("--noise", default="", help="stds of a noisy level plate, e.g. 0.003,0.01")
    p.add_argument("--tag", default="cpu")
    args = p.parse_args(argv)
    noise = tuple(float(x) for x in args.noise.split(",") if x)
    if any(not np.isfinite(x) or x <= 0 for x in noise):
        p.error(f"--noise: stds must be finite and > 0, got {args.noise!r}")
    tasks = args.tasks.split(",")
    unknown = sorted(set(tasks) - set(TASKS))
    if unknown:
        p.error(f"--tasks: unknown {unknown}; known: {sorted(TASKS)}")
    jac = tilt_jacobian()
    rows = []
    header = ("| variant | freq (Hz) | task | amplitude / tolerance (rad) | baseline | success "
              "| balancing error | tracking error | max reference deviation (rad) "
              "| violations | levelable | seconds |")
    lines = [header, "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    print(header)
    for variant in args.variants.split(","):
        for freq in (float(f) for f in args.freqs.split(",")):
            for task in tasks:
                t0 = time.time()
                result, env = outcomes(variant, freq, TASKS[task], args.episodes, noise)
                wall = time.time() - t0
                share = levelable_share(env, jac)
                amp = ", ".join(f"{a:g}" for a in np.unique(env.reference_amplitude))
                for name, r in result.items():
                    rows.append({"variant": variant, "freq": freq, "task": task,
                                 "reference_amplitude": env.reference_amplitude.tolist(),
                                 "tracking_tolerance": env.tracking_tolerance,
                                 "baseline": name, "episodes": args.episodes,
                                 "levelable": share, "seconds": wall, **r})
                    line = (f"| {variant} | {freq:g} | {task} | {amp} / "
                            f"{env.tracking_tolerance:g} | {name} | "
                            f"{100 * r['success']:.1f}% | {100 * r['balancing_error']:.1f}% | "
                            f"{100 * r['tracking_error']:.1f}% | "
                            f"{r['max_reference_deviation']:.3f} | "
                            f"{100 * r['violation_rate']:.1f}% | {100 * share:.1f}% | "
                            f"{wall:.0f} |")
                    lines.append(line)
                    print(line, flush=True)
    info = machine()
    RESULTS.mkdir(exist_ok=True)
    stem = RESULTS / f"bop_baselines_{args.tag}"
    stem.with_suffix(".json").write_text(json.dumps({"machine": info, "rows": rows}, indent=1))
    stem.with_suffix(".md").write_text(
        f"# Ball on plate: policy-free baselines ({args.episodes} episodes each, safe mode)\n\n"
        f"Machine: {info}. Command: `python benchmarks/bop_baselines.py "
        f"{' '.join(argv if argv is not None else sys.argv[1:])}`.\n\n"
        "Seconds: the wall-clock of a task's baselines together, compilation included. "
        "Amplitudes: the distinct values over the 7 joints (default: 0.4 on joints 1 and 7, "
        "0.1 on 2 to 6).\n\n"
        + "\n".join(lines) + "\n")
    print(f"wrote {stem}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
