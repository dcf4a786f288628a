"""Command line: ``python -m train --task velocity_max --freq 20 --action-mode safe``.

``--out runs/NAME`` names the run folder (default ``runs/<task>_<freq>hz_<mode>_<preset>``);
``--resume`` continues the run in ``--out`` from its last complete checkpoint
(task, frequency, mode and preset default to the saved ones and must match
them if given); ``--init-from CHECKPOINT`` starts a new run from another
run's policy (a warm start, e.g. 240 Hz from a 20 Hz policy). Uses every
local device (brax PPO's multi-device path).
On jax 0.7-0.10 it adds XLA's CPU fusion flag first (:mod:`jaxsafe.xla_flags`).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from jaxsafe.xla_flags import add_cpu_fusion_flag

add_cpu_fusion_flag()  # before anything imports jax

from train.checkpoints import CheckpointError  # noqa: E402
from train.presets import PRESETS  # noqa: E402


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default=None, help="environment name (envs registry)")
    p.add_argument("--freq", type=float, default=None, help="decision frequency (Hz)")
    p.add_argument("--action-mode", default=None,
                   help="safe, penalty_soft or penalty_hard (default safe)")
    p.add_argument("--preset", default=None, choices=sorted(PRESETS),
                   help="settings (train/presets.py; default smoke)")
    p.add_argument("--out", default=None, help="run folder")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--backend", default=None, help="override the preset's env backend")
    p.add_argument("--trajectories", type=int, default=None,
                   help="override the preset's training budget (episodes)")
    p.add_argument("--max-seconds", type=float, default=None,
                   help="override the preset's wall-clock budget (s)")
    p.add_argument("--num-envs", type=int, default=None, help="override preset.num_envs")
    p.add_argument("--seed", type=int, default=None, help="override preset.seed")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override any preset field (VALUE parsed as JSON), repeatable")
    p.add_argument("--env", default=None,
                   help='extra env config as JSON, e.g. \'{"episode_seconds": 5}\'')
    p.add_argument("--init-from", default=None, metavar="CHECKPOINT",
                   help="warm start: the policy (and observation statistics) of a checkpoint "
                        "folder or of a run folder's final parameters; value network afresh")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def build_config(args: argparse.Namespace):
    from train.runner import RunConfig, load_run_config, resolve_checkpoint

    saved = None
    if args.resume:
        if args.out is None:
            raise ValueError("out: --resume needs --out (the run folder)")
        saved = load_run_config(args.out)
    overrides = {k: v for k, v in (("backend", args.backend),
                                   ("trajectories", args.trajectories),
                                   ("max_seconds", args.max_seconds),
                                   ("num_envs", args.num_envs),
                                   ("seed", args.seed)) if v is not None}
    for item in args.set:
        field, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"set: expected FIELD=VALUE, got {item!r}")
        try:
            overrides[field] = json.loads(value)
        except json.JSONDecodeError:
            overrides[field] = value
    env_extra = json.loads(args.env) if args.env else {}
    if saved is not None:
        base = saved.preset.to_dict()
        given = {k: v for k, v in overrides.items() if k != "backend"}
        mismatch = {k: (base[k], v) for k, v in given.items() if base[k] != v}
        if args.preset is not None and args.preset != saved.preset_name:
            mismatch["preset"] = (saved.preset_name, args.preset)
        for key, value in (("task", args.task), ("freq", args.freq),
                           ("action_mode", args.action_mode), ("backend", args.backend),
                           *env_extra.items()):
            current = saved.task if key == "task" else saved.env.get(key)
            if value is not None and value != current:
                mismatch[key] = (current, value)
        if args.init_from is not None:
            given_source = str(resolve_checkpoint(args.init_from))
            if given_source != saved.init_from:
                mismatch["init_from"] = (saved.init_from, given_source)
        if mismatch:
            raise ValueError("resume: arguments differ from the saved run: " + ", ".join(
                f"{k} saved {a!r} given {b!r}" for k, (a, b) in mismatch.items()))
        return saved
    env_overrides = dict(env_extra)
    if args.backend is not None:
        env_overrides["backend"] = args.backend
    return RunConfig.create(task=args.task or "velocity_max", freq=args.freq or 20.0,
                            action_mode=args.action_mode or "safe",
                            preset=args.preset or "smoke", env_overrides=env_overrides,
                            preset_overrides=overrides, init_from=args.init_from)


def main(argv=None) -> int:
    args = parse(argv)
    from train.runner import default_out, train

    out = args.out
    try:
        config = build_config(args)
        out = pathlib.Path(args.out) if args.out else default_out(config)
        print(f"run folder: {out}", file=sys.stderr)
        result = train(config, out, resume=args.resume, progress=not args.no_progress)
    except (ValueError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted; continue with: python -m train --out {out} --resume",
              file=sys.stderr)
        return 130
    s = result.summary
    print(json.dumps({"out": str(result.out), "final_step": s["final_step"],
                      "wall_s": round(s["wall_s"], 1), "final": s["final"],
                      "stopped_early": s["stopped_early"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
