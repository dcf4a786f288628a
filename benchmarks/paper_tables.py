"""Our Tables I-III beside the paper's: ``python benchmarks/paper_tables.py [RUN ...]``.

Reads ``evaluation.json`` (written by ``python -m train.evaluate RUN``) and
``summary.json`` of every run folder given, then of those listed in
``--runs-file`` (default: every run under ``--runs-dir runs``). The committed
table is rebuilt by ``--runs-file benchmarks/results/paper_tables_runs.txt``
(``tests/test_paper_tables.py`` checks). With ``--evaluate`` it first
evaluates runs that have none (``--episodes``, 1000 by default). An
evaluation file given instead of a folder (``RUN/evaluation_TAG.json``, from
``train.evaluate --tag``) is read as it is, its row named with the tag. Writes
``benchmarks/results/paper_tables.md`` (and ``.json``): one row per run, our
numbers next to the paper's (Kiemel & Kroeger, ICRA 2021, Tables I-III, as
listed in ``../shared/FACTS.md``), with the card and the training wall-clock
(compilation included) of each run, and the machine this script ran on.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"

# Paper Table I: (freq, action_mode) -> (avg velocity, violation rate).
PAPER_TABLE1 = {
    (240.0, "safe"): (0.91, 0.0), (240.0, "penalty_soft"): (0.51, 0.080),
    (240.0, "penalty_hard"): (0.71, 0.527),
    (20.0, "safe"): (0.88, 0.0), (20.0, "penalty_soft"): (0.44, 0.012),
    (20.0, "penalty_hard"): (0.58, 0.415),
}
# Paper Table II: freq -> (random, trained, optimal avg velocity, trajectories to converge).
PAPER_TABLE2 = {
    240.0: (0.212, 0.912, 0.921, 48_900), 120.0: (0.268, 0.908, 0.920, 62_650),
    20.0: (0.431, 0.880, 0.919, 107_250), 10.0: (0.487, 0.865, 0.913, 128_250),
}
# Paper Table III success rates: (variant, freq) -> success ("no adaptations": freq None).
PAPER_TABLE3 = {
    ("in_place", 240.0): 0.005, ("in_place", 120.0): 0.811, ("in_place", 20.0): 0.994,
    ("in_place", 2.5): 0.0, ("in_place", None): 0.006,
    ("on_plate", 240.0): 0.335, ("on_plate", 120.0): 0.858, ("on_plate", 20.0): 0.985,
    ("on_plate", 2.5): 0.948, ("on_plate", None): 0.047,
}

# Ball on plate's task before session 29 (envs/ball_on_plate.py at 3c98047): an
# evaluation without ``env_resolved`` was written then, and unless its run set
# these fields they had these defaults. Holding still passed that task
# (benchmarks/results/bop_baselines.md).
BOP_DEFAULTS_BEFORE_S29 = {"reference_amplitude": 0.1, "tracking_tolerance": 0.25}


def _bop_task(ev: dict) -> str:
    """``amplitude / tolerance`` (rad) of a ball-on-plate evaluation's task."""
    cfg = ev.get("env_resolved") or {**BOP_DEFAULTS_BEFORE_S29, **ev["env"]}
    amp = cfg["reference_amplitude"]
    amp = ", ".join(f"{a:g}" for a in amp) if isinstance(amp, (list, tuple)) else f"{amp:g}"
    return f"{amp} / {cfg['tracking_tolerance']:g}"


def _discover(runs_dir: pathlib.Path) -> list[pathlib.Path]:
    return sorted(p for p in runs_dir.iterdir() if (p / "config.json").is_file()) \
        if runs_dir.is_dir() else []


def _load(run: pathlib.Path, evaluate: bool, episodes: int) -> dict | None:
    """The evaluation of run folder ``run`` (or the evaluation file ``run``),
    with ``folder``: the name of the folder it was read from, which names its
    row (results copied under another name than the run's own stay apart)."""
    if run.suffix == ".json":  # an evaluation file itself, e.g. evaluation_TAG.json
        return {**json.loads(run.read_text()), "folder": run.parent.name}
    path = run / "evaluation.json"
    if not path.is_file():
        if not evaluate:
            print(f"skip {run}: no evaluation.json (pass --evaluate)", file=sys.stderr)
            return None
        from train.evaluate import evaluate as run_evaluation

        run_evaluation(run, episodes)
    return {**json.loads(path.read_text()), "folder": run.name}


def _variant(ev: dict) -> str | None:
    task = ev["task"]
    if not task.startswith("ball_on_plate"):
        return None
    if ev["env"].get("variant"):
        return ev["env"]["variant"]
    # "ball_on_plate" itself defaults to in_place (envs.ball_on_plate.default_config).
    return task.removeprefix("ball_on_plate_") if task != "ball_on_plate" else "in_place"


def _f(x, spec=".3f"):
    return "-" if x is None else format(x, spec)


def _p(x):
    return "-" if x is None else f"{100 * x:.1f}%"


def _card(ev: dict) -> str:
    d = ev.get("train_devices") or {}
    from train.checkpoints import run_folder

    card = f"{d.get('count', '?')} x {d.get('kind', '?')}, preset {ev.get('preset', '?')}"
    if ev.get("trained_by", ev["run"]) != ev["run"]:  # a policy evaluated where not trained
        card += f", policy of {pathlib.Path(ev['trained_by']).name}"
    if ev.get("init_from"):
        card += f", warm start from {run_folder(ev['init_from']).name}"
    prior = (ev.get("env_resolved") or {}).get("prior", "reference")
    if prior != "reference":  # ball on plate: the baseline a prior_residual policy adapts
        card += f", prior {prior.replace('_', ' ')}"
    return card


def _wall(ev: dict) -> str:
    return _f(ev.get("train_wall_s"), ".0f")


def tables(evals: list[dict]) -> str:
    """The markdown of Tables I-III for the evaluations given."""
    t1 = ["## Table I: velocity maximization", "",
          "| run | freq | mode | avg velocity (ours / paper) | violations (ours / paper) "
          "| max pos | max vel | card | train wall-clock (s) |",
          "|---|---|---|---|---|---|---|---|---|"]
    t2 = ["## Table II: average velocity, random / trained / optimal, and convergence", "",
          "| run | freq | random (ours / paper) | trained (ours / paper) "
          "| optimal (ours, computed / paper) | trajectories to converge (ours / paper) "
          "| card | train wall-clock (s) |", "|---|---|---|---|---|---|---|---|"]
    t3 = ["## Table III: ball on plate", "",
          "Task `0.1 / 0.25` is the one before session 29: holding still passes it in every "
          "episode at 20 Hz, in place and on plate (`benchmarks/results/bop_baselines_cpu.md`), "
          "so those rows' success rates do not show balancing. On the task since (the first "
          "numbers: reference amplitude per joint) holding still passes 5.7% and following the "
          "reference 0.0%; holding the plate level passes 15.0% in place but 87.6% on plate "
          "(20 Hz, 1000 episodes each).", "",
          "| run | variant | freq | task: amplitude / tolerance (rad) | success (ours / paper) "
          "| balancing error | tracking error | card | train wall-clock (s) |",
          "|---|---|---|---|---|---|---|---|---|"]
    for ev in evals:
        freq, mode = float(ev["env"]["freq"]), ev["env"].get("action_mode", "safe")
        tr = ev["trained"]
        tag = f" [{ev['tag']}]" if ev.get("tag") else ""
        folder = ev.get("folder") or pathlib.Path(ev["run"]).name
        name = f"{folder}{tag} ({tr['episodes']} episodes)"
        variant = _variant(ev)
        if variant is None:
            paper = PAPER_TABLE1.get((freq, mode), (None, None))
            t1.append(f"| {name} | {freq:g} | {mode} | {_f(tr['avg_velocity'])} / "
                      f"{_f(paper[0], '.2f')} | {_p(tr['violation_rate'])} / {_p(paper[1])} | "
                      f"{_f(tr['max_pos_max'])} | {_f(tr['max_vel_max'])} | {_card(ev)} | "
                      f"{_wall(ev)} |")
            if mode == "safe":
                p2 = PAPER_TABLE2.get(freq, (None,) * 4)
                conv = ev.get("convergence") or {}
                rnd = (ev.get("random") or {}).get("avg_velocity")
                opt = (ev.get("optimal") or {}).get("avg_velocity")
                t2.append(f"| {name} | {freq:g} | {_f(rnd)} / {_f(p2[0])} | "
                          f"{_f(tr['avg_velocity'])} / {_f(p2[1])} | {_f(opt)} / {_f(p2[2])} | "
                          f"{_f(conv.get('trajectories'), '.0f')} / {_f(p2[3], ',')} | "
                          f"{_card(ev)} | {_wall(ev)} |")
        else:
            task = _bop_task(ev)
            paper = PAPER_TABLE3.get((variant, freq))
            t3.append(f"| {name} | {variant} | {freq:g} | {task} | "
                      f"{_p(tr.get('success_rate'))} / {_p(paper)} | "
                      f"{_p(tr.get('balancing_error_rate'))} | "
                      f"{_p(tr.get('tracking_error_rate'))} | {_card(ev)} | {_wall(ev)} |")
            # Baselines: the paper's (the reference followed, no policy), holding
            # still and holding the plate level (not in the paper: a task they
            # pass needs no balancing).
            for key, label, theirs in (
                    ("no_adaptations", "no adaptations", PAPER_TABLE3.get((variant, None))),
                    ("hold_still", "hold still", None), ("level_plate", "level plate", None)):
                base = ev.get(key)
                if base:
                    t3.append(f"| {name}: {label} | {variant} | {freq:g} | {task} | "
                              f"{_p(base.get('success_rate'))} / {_p(theirs)} | "
                              f"{_p(base.get('balancing_error_rate'))} | "
                              f"{_p(base.get('tracking_error_rate'))} | - | - |")
    out = []
    for table in (t1, t2, t3):
        if sum(row.startswith("| ") for row in table) > 1:  # a row besides the header
            out += table + [""]
    return "\n".join(out)


def read_runs_file(path: str | pathlib.Path) -> list[pathlib.Path]:
    """The run folders and evaluation files listed in ``path``, one per line,
    relative to the repository root (blank lines and ``#`` comments skipped).
    ``ValueError`` naming the file and line of an entry that does not exist."""
    path = pathlib.Path(path)
    runs = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        entry = line.split("#", 1)[0].strip()
        if not entry:
            continue
        run = ROOT / entry
        if not run.exists():
            raise ValueError(f"runs file {path}, line {number}: {entry} does not exist")
        runs.append(run)
    return runs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="*", help="run folders, or evaluation JSON files "
                   "(evaluation_TAG.json; default: all runs under --runs-dir)")
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--runs-file", help="a file listing the runs, one per line, relative to "
                   "the repository root (benchmarks/results/paper_tables_runs.txt: the "
                   "committed table's rows); read after the runs given")
    p.add_argument("--evaluate", action="store_true", help="evaluate runs that have none")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--out", default=str(RESULTS / "paper_tables.md"))
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(HERE))
    from throughput import machine

    runs = [pathlib.Path(r) for r in args.runs]
    if args.runs_file:
        try:
            runs += read_runs_file(args.runs_file)
        except (OSError, ValueError) as exc:
            p.error(f"--runs-file: {exc}")
    runs = runs or _discover(pathlib.Path(args.runs_dir))
    evals = [ev for ev in (_load(r, args.evaluate, args.episodes) for r in runs) if ev]
    if not evals:
        print("no evaluated runs", file=sys.stderr)
        return 1
    text = ("# Paper tables: ours beside Kiemel & Kroeger (ICRA 2021)\n\n"
            f"Tables written on: {machine()}. Each row names the card its run trained on and "
            "its training wall-clock (compilation included). Avg velocity: mean over joints "
            "and decision steps of |v| / v_max over 5 s episodes; violations: fraction of "
            "episodes with at least one continuous-time violation.\n\n" + tables(evals))
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps(evals, indent=1, sort_keys=True))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
