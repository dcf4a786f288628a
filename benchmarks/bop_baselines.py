"""Ball on plate's two policy-free baselines, per task: does a success need balancing?

``python benchmarks/bop_baselines.py [--episodes 1000] [--freqs 20,2.5]
[--tasks 0.2/0.1,0.1/0.25] [--variants in_place,on_plate] [--tag cpu]``

For every variant, frequency and task (``amplitude/tolerance``: the
reference's ``reference_amplitude`` and the ``tracking_tolerance``, rad),
``--episodes`` episodes (safe mode, MJX physics, the environment's defaults
otherwise) of

* ``no adaptations`` (:func:`envs.ball_on_plate.no_adaptations_policy`, the
  paper's baseline): the reference followed, the ball ignored;
* ``hold still`` (:func:`envs.ball_on_plate.hold_still_policy`): the arm kept
  at the home pose, where the plate is level.

A task in which holding still succeeds does not test balancing: a trained
policy's success rate there says nothing. ``0.1/0.25`` is the task before
session 29, ``0.2/0.1`` its defaults since. At 2.5 Hz the episode lasts 6 s
(5 s is not a whole number of 0.4 s steps). Prints a table and writes
``benchmarks/results/bop_baselines_<tag>.json`` and ``.md`` with the machine.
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
from throughput import machine  # noqa: E402

jax.config.update("jax_enable_x64", False)  # environments run in float32

import envs  # noqa: E402
from envs.ball_on_plate import episode_outcome, hold_still_policy, no_adaptations_policy  # noqa: E402,I001
from train.evaluate import episode_metrics_of  # noqa: E402

RESULTS = HERE / "results"
POLICIES = {"no adaptations": no_adaptations_policy, "hold still": hold_still_policy}


def episode_seconds(freq: float) -> float:
    """5 s (the paper's episodes) where that is a whole number of steps, else 6 s."""
    steps = 5.0 * freq
    return 5.0 if abs(steps - round(steps)) < 1e-9 else 6.0


def outcomes(variant: str, freq: float, amplitude: float, tolerance: float,
             episodes: int, seed: int = 0) -> dict[str, dict]:
    """Per baseline: Table III's rates and the largest reference deviation (rad)."""
    env = envs.make("ball_on_plate", variant=variant, freq=freq,
                    episode_seconds=episode_seconds(freq), reference_amplitude=amplitude,
                    tracking_tolerance=tolerance)
    values = episode_metrics_of(env, [make(env) for make in POLICIES.values()], episodes, seed)
    out = {}
    for name, v in zip(POLICIES, values):
        # episode_outcome reads (steps, episodes); an episode's worst step decides.
        rates = episode_outcome({"tracking_failed": v["tracking_failed_max"][None],
                                 "balancing_failed": v["balancing_failed_max"][None]})
        out[name] = {**rates, "max_reference_deviation": float(v["reference_deviation_max"].max()),
                     "violation_rate": float(v["violation"].mean())}
    return out


def _task(text: str) -> tuple[float, float]:
    try:
        amplitude, tolerance = (float(x) for x in text.split("/"))
    except ValueError:
        raise SystemExit(f"--tasks: {text!r} is not amplitude/tolerance") from None
    return amplitude, tolerance


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--freqs", default="20,2.5")
    p.add_argument("--tasks", default="0.2/0.1,0.1/0.25")
    p.add_argument("--variants", default="in_place,on_plate")
    p.add_argument("--tag", default="cpu")
    args = p.parse_args(argv)
    rows = []
    header = ("| variant | freq (Hz) | amplitude / tolerance (rad) | baseline | success "
              "| balancing error | tracking error | max reference deviation (rad) "
              "| violations | seconds |")
    lines = [header, "|---|---|---|---|---|---|---|---|---|---|"]
    print(header)
    for variant in args.variants.split(","):
        for freq in (float(f) for f in args.freqs.split(",")):
            for amplitude, tolerance in (_task(t) for t in args.tasks.split(",")):
                t0 = time.time()
                result = outcomes(variant, freq, amplitude, tolerance, args.episodes)
                wall = time.time() - t0
                for name, r in result.items():
                    rows.append({"variant": variant, "freq": freq, "amplitude": amplitude,
                                 "tolerance": tolerance, "baseline": name,
                                 "episodes": args.episodes, "seconds": wall, **r})
                    line = (f"| {variant} | {freq:g} | {amplitude:g} / {tolerance:g} | {name} | "
                            f"{100 * r['success']:.1f}% | {100 * r['balancing_error']:.1f}% | "
                            f"{100 * r['tracking_error']:.1f}% | "
                            f"{r['max_reference_deviation']:.3f} | "
                            f"{100 * r['violation_rate']:.1f}% | {wall:.0f} |")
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
        "Seconds: the wall-clock of both baselines of a row together, compilation included.\n\n"
        + "\n".join(lines) + "\n")
    print(f"wrote {stem}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
