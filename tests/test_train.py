"""Training (train/): a short PPO run on two forced CPU devices, killed and resumed;
checkpoint errors; evaluation; the optimal reference; the jax shim.

The module fixture runs ``python -m train`` in a subprocess with
``--xla_force_host_platform_device_count=2`` (brax PPO's multi-device path,
issue 6's CPU requirement), kills it with SIGKILL once its first checkpoint is
complete, and resumes it to the end with ``--resume``. Everything else reads
that run folder (copies of it where a test damages it).
"""

from __future__ import annotations

import atexit
import hashlib
import json
import logging
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

# A tiny run: 32 envs over 2 devices, 5-step unrolls, 2 minibatches -> 320 env steps
# per training step; 6 evaluations over 20 episodes of 100 steps (20 Hz, 5 s).
TINY = ["--set", "num_envs=32", "--set", "batch_size=32", "--set", "num_minibatches=2",
        "--set", "unroll_length=5", "--set", "num_updates_per_batch=1",
        "--set", "num_evals=6", "--set", "num_eval_envs=8", "--trajectories", "20",
        # The solver as a loop: these runs are mostly compile, which it cuts
        # (a tiny run: 239 s against 342 s unrolled, session 22).
        "--env", '{"solver_unroll": false}']
# Generous: one compile of brax PPO is ~30 s on the 2-core CPU, and 300 s ran
# out in a CI dry run on a loaded one.
RUN_TIMEOUT_S = 600
POLL_S = 0.05


# One persistent compilation cache for this module's training subprocesses: the
# resumed run (and any later one) loads the programs the first run compiled
# instead of compiling them again (brax PPO's compile dominates a tiny run).
_COMPILE_CACHE = pathlib.Path(tempfile.mkdtemp(prefix="jaxsafe-test-train-cache-"))
atexit.register(shutil.rmtree, _COMPILE_CACHE, ignore_errors=True)


def _env(devices: int) -> dict:
    env = os.environ.copy()
    env["XLA_FLAGS"] = (f"--xla_force_host_platform_device_count={devices} "
                        "--xla_cpu_use_fusion_emitters=false")
    env["JAX_COMPILATION_CACHE_DIR"] = str(_COMPILE_CACHE)
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("JAX_ENABLE_X64", None)
    return env


def _train_cmd(out: pathlib.Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "train", "--task", "velocity_max", "--freq", "20",
            "--action-mode", "safe", "--preset", "smoke", "--out", str(out), "--no-progress",
            *TINY, *extra]


def _complete(out: pathlib.Path) -> list[pathlib.Path]:
    from train import checkpoints

    return checkpoints.complete_checkpoints(out / "checkpoints")


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    """Train on 2 devices, SIGKILL after the first checkpoint, resume to the end."""
    cwd = tmp_path_factory.mktemp("train")
    out = cwd / "run"
    # A relative --out (orbax itself only takes absolute paths).
    proc = subprocess.Popen(_train_cmd(pathlib.Path("run")), cwd=cwd, env=_env(2),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + RUN_TIMEOUT_S
    while not _complete(out) and proc.poll() is None and time.time() < deadline:
        time.sleep(POLL_S)
    killed_at = [p.name for p in _complete(out)]
    finished_before_kill = proc.poll() is not None
    proc.send_signal(signal.SIGKILL)
    log1 = proc.communicate()[0]
    assert not finished_before_kill, f"the first run ended before it was killed:\n{log1[-3000:]}"
    assert killed_at, f"no checkpoint before the timeout:\n{log1[-3000:]}"
    assert not (out / "final").exists()
    # Resume with only --out: task, frequency, mode and preset come from config.json.
    resumed = subprocess.run([sys.executable, "-m", "train", "--out", "run", "--resume",
                              "--no-progress"], cwd=cwd, env=_env(2), capture_output=True,
                             text=True, timeout=RUN_TIMEOUT_S)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    return {"out": out, "killed_at": killed_at, "stdout": resumed.stdout}


def test_run_folder_after_kill_and_resume(run):
    from train import checkpoints

    out = run["out"]
    config = json.loads((out / "config.json").read_text())
    assert config["task"] == "velocity_max" and config["env"]["freq"] == 20.0
    assert config["preset"]["num_envs"] == 32
    summary = json.loads((out / "summary.json").read_text())
    seg = summary["segments"][-1]
    assert seg["resumed"] and seg["devices"]["count"] == 2  # both forced devices used
    first_step = int(run["killed_at"][-1])
    assert seg["from_step"] == first_step > 0
    assert summary["final_step"] >= summary["total_steps"] == 20 * 100
    steps = [int(p.name) for p in _complete(out)]
    assert steps == sorted(steps) and steps[-1] == summary["final_step"]
    # One per evaluation after step 0, across both processes (at least the killed
    # run's first and two of the resumed run's).
    assert len(steps) >= 3 and int(run["killed_at"][0]) == steps[0]
    for folder in _complete(out):
        checkpoints.verify(folder)
    final = checkpoints.latest(out / "final")
    assert checkpoints.verify(final)["step"] == summary["final_step"]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows[0]["step"] == 0 and rows[-1]["step"] == summary["final_step"]
    assert {r["segment"] for r in rows} == {0, 1}
    walls = [r["wall_s"] for r in rows if r["segment"] == 1]
    assert walls == sorted(walls) and walls[0] > 0
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "tb").iterdir())
    assert json.loads(run["stdout"].strip().splitlines()[-1])["final_step"] == steps[-1]


def test_resumed_parameters_continue_from_the_checkpoint(run):
    """The resumed segment starts from the checkpoint's parameters, not a fresh init:
    its first evaluation equals an independent evaluation of the checkpoint."""
    from train.evaluate import episode_metrics, load_policy
    from train.runner import load_run_config, make_env

    out = run["out"]
    step = int(run["killed_at"][-1])
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    resumed_start = [r for r in rows if r["step"] == step and r["segment"] == 1]
    assert resumed_start, "the resumed run logs the evaluation of its restored start"
    config = load_run_config(out)
    env = make_env(config)
    policy, manifest = load_policy(out / "checkpoints" / run["killed_at"][-1], config, env)
    assert manifest["step"] == step
    # Resets at rest at zero and a deterministic policy: every episode is the same.
    # The batch must be brax's (num_eval_envs): rounding differs with the batch
    # layout, and the closed loop amplifies it (measured here: 0.3242 with 1
    # episode, 0.3272 with 8, 0.3217 with 64, for the same parameters).
    batch = config.preset.num_eval_envs
    mine = float(episode_metrics(env, policy, batch)["velocity"].mean())
    assert resumed_start[0]["eval/avg_velocity"] == pytest.approx(mine, rel=1e-5)
    assert mine != pytest.approx(rows[0]["eval/avg_velocity"], abs=1e-3)  # not the init


def _tree_digest(folder: pathlib.Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(folder).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def _cli(argv: list[str], capsys) -> tuple[int, str]:
    from train.__main__ import main

    code = main(argv)
    return code, capsys.readouterr().err


def test_corrupted_checkpoint_is_a_clear_error_and_nothing_is_lost(run, tmp_path, capsys):
    copy = tmp_path / "run"
    shutil.copytree(run["out"], copy)
    last = _complete(copy)[-1]
    victim = max((p for p in last.rglob("*") if p.is_file() and p.name != "manifest.json"),
                 key=lambda p: p.stat().st_size)
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    before = _tree_digest(copy)
    code, err = _cli(["--out", str(copy), "--resume", "--no-progress"], capsys)
    assert code == 2
    assert "corrupted" in err and victim.name in err
    assert _tree_digest(copy) == before


def test_missing_checkpoint_and_unfinished_save(run, tmp_path, capsys):
    from train import checkpoints

    copy = tmp_path / "run"
    shutil.copytree(run["out"], copy)
    # An unfinished save (no manifest) is skipped: the previous one is the latest.
    complete = _complete(copy)
    (complete[-1] / "manifest.json").unlink()
    assert checkpoints.latest(copy / "checkpoints") == complete[-2]
    with pytest.raises(checkpoints.CheckpointError, match="did not finish"):
        checkpoints.verify(complete[-1])
    shutil.rmtree(copy / "checkpoints")
    code, err = _cli(["--out", str(copy), "--resume", "--no-progress"], capsys)
    assert code == 2 and "no complete checkpoint" in err
    code, err = _cli(["--out", str(tmp_path / "nothing"), "--resume"], capsys)
    assert code == 2 and "config.json" in err


def test_existing_run_is_not_overwritten_and_resume_args_must_match(run, capsys):
    before = _tree_digest(run["out"])
    code, err = _cli(["--out", str(run["out"]), *TINY], capsys)
    assert code == 2 and "already holds a run" in err
    code, err = _cli(["--out", str(run["out"]), "--resume", "--freq", "240"], capsys)
    assert code == 2 and "freq" in err
    assert _tree_digest(run["out"]) == before


def test_resume_refuses_a_changed_environment(run, tmp_path, capsys):
    """environment.json holds the environment's whole config (defaults too);
    a run whose environment changed since it started (here: as if a default
    of jerk_factor had moved) is not resumed, and nothing is written."""
    copy = tmp_path / "run"
    shutil.copytree(run["out"], copy)
    saved = json.loads((copy / "environment.json").read_text())
    config = json.loads((copy / "config.json").read_text())
    assert set(config["env"]) < set(saved) and saved["jerk_factor"] == 1.0
    assert all(saved[k] == v for k, v in config["env"].items())
    (copy / "environment.json").write_text(json.dumps({**saved, "jerk_factor": 0.5}))
    before = _tree_digest(copy)
    code, err = _cli(["--out", str(copy), "--resume", "--no-progress"], capsys)
    assert code == 2 and "environment differs" in err and "jerk_factor" in err
    assert _tree_digest(copy) == before


def test_evaluate_writes_tables(run, tmp_path):
    from train.evaluate import evaluate

    copy = tmp_path / "run"
    shutil.copytree(run["out"], copy)
    result = evaluate(copy, episodes=16)
    t = result["trained"]
    assert t["episodes"] == 16 and 0.0 <= t["avg_velocity"] <= 1.0
    assert t["violation_rate"] == 0.0  # safe mode: no continuous-time violation
    assert t["ct_violation_max"] <= 1e-4  # float32 guarantee of the library
    assert t["max_pos_max"] <= 1.0 + 1e-4 and t["max_vel_max"] <= 1.0 + 1e-4
    assert result["optimal"]["avg_velocity"] > result["random"]["avg_velocity"] + 0.3
    # The computed optimum (test_reference_is_safe_and_near_the_papers_optimum
    # checks it from other starts too, slow-marked): paper 0.919 at 20 Hz.
    assert 0.91 <= result["optimal"]["avg_velocity"] <= 1.0
    assert result["optimal"]["ct_violation_max"] <= 1e-4
    assert result["convergence"] is None or result["convergence"]["trajectories"] > 0
    md = (copy / "evaluation.md").read_text()
    assert "Table I" in md and "Table II" in md
    assert json.loads((copy / "evaluation.json").read_text())["step"] == result["step"]
    assert result["env_resolved"] == json.loads((copy / "environment.json").read_text())


def test_smoke_preset_builds_every_task_on_its_default_backend():
    """The smoke preset names no backend: velocity_max gets its kinematic one,
    ball on plate its only one, mjx (a fixed "kinematic" was refused there)."""
    import envs
    from train.runner import RunConfig

    backends = {}
    for task in ("velocity_max", "ball_on_plate_in_place", "ball_on_plate_on_plate"):
        config = RunConfig.create(task, 20, "safe", preset="smoke")
        backends[task] = envs.make(config.task, **config.env)._backend
    assert backends == {"velocity_max": "kinematic", "ball_on_plate_in_place": "mjx",
                        "ball_on_plate_on_plate": "mjx"}


def _synthetic_summary(**fields) -> dict:
    """One policy's summary as train.evaluate writes it, with ``fields`` changed."""
    out = {"episodes": 10, "avg_velocity": 0.1, "violation_rate": 0.0, "max_pos_mean": 0.5,
           "max_pos_max": 0.6, "max_vel_mean": 0.5, "max_vel_max": 0.6}
    out.update(fields)
    return out


def test_table3_has_trained_random_and_baseline_rows():
    """Ball on plate: the evaluation's markdown and paper_tables list the
    trained policy beside random actions, the no-adaptations baseline and
    holding still, each with its own rates, and paper_tables names the task
    (amplitude / tolerance) of each row: the resolved config where the
    evaluation has one, else the defaults before session 29 (synthetic
    evaluation: no training needed)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from paper_tables import tables

    from train.evaluate import markdown

    def summary(success, balance, track):
        return _synthetic_summary(success_rate=success, balancing_error_rate=balance,
                                  tracking_error_rate=track)

    ev = {"run": "runs/bop", "task": "ball_on_plate_on_plate", "env": {"freq": 20.0},
          "preset": "paper", "step": 5, "seed": 0, "episode_length": 100,
          "trained": summary(0.9, 0.1, 0.0), "random": summary(0.2, 0.7, 0.1),
          "no_adaptations": summary(0.05, 0.95, 0.0), "hold_still": summary(0.01, 0.0, 0.99),
          "level_plate": summary(0.3, 0.7, 0.0)}
    md = markdown(ev)
    assert "| trained | 90.0% | 10.0% | 0.0% |" in md
    assert "| random | 20.0% | 70.0% | 10.0% |" in md
    assert "| no adaptations | 5.0% | 95.0% | 0.0% |" in md
    assert "| hold still | 1.0% | 0.0% | 99.0% |" in md
    assert "| level plate | 30.0% | 70.0% | 0.0% |" in md
    rows = tables([ev]).splitlines()
    base = [r for r in rows if "no adaptations" in r]
    # ours 5.0% beside the paper's 4.7% (on plate, no adaptations); the task
    # of an evaluation without env_resolved: the defaults before session 29
    assert len(base) == 1 and "| 0.1 / 0.25 | 5.0% / 4.7% | 95.0% | 0.0% |" in base[0]
    still = [r for r in rows if "hold still" in r]
    assert len(still) == 1 and "| 0.1 / 0.25 | 1.0% / - | 0.0% | 99.0% |" in still[0]
    level = [r for r in rows if "level plate" in r]
    assert len(level) == 1 and "| 30.0% / - | 70.0% | 0.0% |" in level[0]
    resolved = {**ev, "env_resolved": {"reference_amplitude": [0.4, 0.1, 0.1, 0.1, 0.1, 0.1, 0.4],
                                       "tracking_tolerance": 0.1}}
    trained = [r for r in tables([resolved]).splitlines() if r.startswith("| bop (10 episodes) |")]
    assert len(trained) == 1
    assert "| 0.4, 0.1, 0.1, 0.1, 0.1, 0.1, 0.4 / 0.1 | 90.0% / 98.5% |" in trained[0]


def test_first_reaching_line_only_in_safe_mode():
    """A penalty-mode policy runs past the velocity limits (normalized speed
    above 1 from step 0), so 'first evaluation >= 0.90' is printed for safe
    mode only."""
    from train.evaluate import markdown

    t = _synthetic_summary(episodes=4, avg_velocity=1.2, violation_rate=1.0, max_pos_mean=2.0,
                           max_pos_max=2.0, max_vel_mean=3.0, max_vel_max=3.0)
    base = {"run": "runs/x", "task": "velocity_max", "preset": "smoke", "step": 5,
            "seed": 0, "episode_length": 100, "trained": t, "random": t,
            "first_avg_velocity_0.90": {"step": 0, "wall_s": 5.0}}
    safe = markdown({**base, "env": {"freq": 20.0, "action_mode": "safe"}})
    penalty = markdown({**base, "env": {"freq": 20.0, "action_mode": "penalty_hard"}})
    assert "First evaluation with average velocity" in safe
    assert "First evaluation with average velocity" not in penalty


def test_evaluate_with_changed_env_writes_a_tagged_file(run, tmp_path):
    """--env / --tag: episodes from varied starts into evaluation_TAG.json;
    the run's own evaluation.json is not written; bad overrides name the field."""
    from train.evaluate import evaluate, main

    copy = tmp_path / "run"
    shutil.copytree(run["out"], copy)
    (copy / "evaluation.json").unlink(missing_ok=True)
    with pytest.raises(ValueError, match="tag"):
        evaluate(copy, episodes=4, env_overrides={"init_pos_fraction": 0.5})
    with pytest.raises(ValueError, match="freq"):
        evaluate(copy, episodes=4, env_overrides={"freq": 10.0}, tag="f")
    with pytest.raises(ValueError, match="no_such_field"):
        evaluate(copy, episodes=4, env_overrides={"no_such_field": 1}, tag="x")
    assert main([str(copy), "--env", "[1]", "--tag", "x"]) == 2  # not an object
    result = evaluate(copy, episodes=8, env_overrides={"init_pos_fraction": 0.5},
                      tag="starts", references=False)
    assert result["env"]["init_pos_fraction"] == 0.5 and result["tag"] == "starts"
    assert result["trained"]["violation_rate"] == 0.0  # safe mode, from any start
    saved = json.loads((copy / "evaluation_starts.json").read_text())
    assert saved["env_overrides"] == {"init_pos_fraction": 0.5}
    assert "init_pos_fraction" in (copy / "evaluation_starts.md").read_text()
    assert not (copy / "evaluation.json").exists()
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from paper_tables import _load, tables

    assert "[starts] (8 episodes)" in tables([_load(copy / "evaluation_starts.json",
                                                    False, 8)])


@pytest.fixture(scope="module")
def warm(run, tmp_path_factory) -> pathlib.Path:
    """A warm start from the module's run with a budget of 1e-6 s: it stops
    at its first evaluation after step 0. (Same programs as the module's run:
    its compilation cache makes this one quick.)"""
    out = tmp_path_factory.mktemp("warm") / "warm"
    done = subprocess.run(_train_cmd(out, "--max-seconds", "1e-6", "--init-from",
                                     str(run["out"])), env=_env(2), capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    return out


def test_wall_clock_budget_stops_after_a_logged_evaluation(warm):
    """--max-seconds stops at the first evaluation past the budget; that
    evaluation is logged and its parameters are the final ones."""
    from train import checkpoints

    summary = json.loads((warm / "summary.json").read_text())
    assert summary["stopped_early"] and 0 < summary["final_step"] < summary["total_steps"]
    rows = [json.loads(line) for line in (warm / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [0, summary["final_step"]]
    final = checkpoints.latest(warm / "final")
    assert checkpoints.verify(final)["step"] == summary["final_step"]
    assert [p.name for p in _complete(warm)] == [final.name]


def test_warm_start_starts_from_the_other_runs_policy(run, warm, tmp_path, capsys):
    """--init-from: a new run whose first evaluation is the source's final
    policy. From rest at zero the deterministic evaluation repeats one episode,
    so its reward equals the source's last evaluation; a policy of another
    architecture, or a path with no checkpoint, is an error naming init_from."""
    from train import checkpoints

    out = tmp_path / "warm"
    shutil.copytree(warm, out)  # evaluate writes into it
    source = checkpoints.latest(run["out"] / "final")
    config = json.loads((out / "config.json").read_text())
    assert config["init_from"] == str(source.resolve())
    first = json.loads((out / "metrics.jsonl").read_text().splitlines()[0])
    last = json.loads((run["out"] / "metrics.jsonl").read_text().splitlines()[-1])
    assert first["step"] == 0
    np.testing.assert_allclose(first["eval/episode_reward"], last["eval/episode_reward"],
                               rtol=1e-5)
    fresh = json.loads((run["out"] / "metrics.jsonl").read_text().splitlines()[0])
    assert first["eval/episode_reward"] != fresh["eval/episode_reward"]  # not a fresh policy
    # The evaluation names the source; a checkpoint of another run is that run's policy.
    from train.evaluate import evaluate, provenance

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from paper_tables import tables

    # 8 episodes, as test_resumed_parameters_continue_from_the_checkpoint: the
    # same program (parameters are arguments), loaded from the compilation cache.
    result = evaluate(out, episodes=8, references=False)
    assert result["trained_by"] == str(out) and result["init_from"] == str(source.resolve())
    assert "warm start from run" in tables([result])
    assert provenance(out, source) == (run["out"].resolve(), None)
    assert "policy of run" in tables([{**result, "trained_by": str(run["out"]),
                                       "init_from": None}])
    code, err = _cli(["--task", "velocity_max", "--freq", "20", "--out", str(tmp_path / "x"),
                      "--no-progress", *TINY, "--set", "policy_architecture=per_joint",
                      "--init-from", str(source)], capsys)
    assert code == 2 and "init_from" in err and "does not fit" in err
    assert not (tmp_path / "x").exists()  # refused before anything was written
    code, err = _cli(["--out", str(tmp_path / "y"), "--init-from", str(tmp_path)], capsys)
    assert code == 2 and "init_from" in err
    assert not (tmp_path / "y").exists()


# 63 s of CI (its own compile of the reference); test_evaluate_writes_tables
# checks the same bounds on the reference from rest at zero.
@pytest.mark.slow
def test_reference_is_safe_and_near_the_papers_optimum():
    import jaxsafe as js
    from train.reference import reference_episode

    freq = 20.0
    limits = js.JointLimits.iiwa7(1 / freq, dtype=np.float32)
    pos0 = jnp.zeros((2, 7), jnp.float32).at[1].set(0.5 * limits.pos_max)
    ref = jax.jit(lambda p: reference_episode(limits, np.float32(1 / freq), 100, p))(pos0)
    # Paper's optimal column at 20 Hz: 0.919; the cruise rule measured 0.914 here.
    assert float(ref.avg_velocity[0]) >= 0.91
    assert float(ref.avg_velocity.max()) <= 1.0
    assert float(ref.worst_violation.max()) <= 1e-4
    # Beats pushing the action to +1 towards the limit (bang-bang on the action).
    dt = np.float32(1 / freq)
    tr = js.rollout(limits, dt, pos0[:1], pos0[:1] * 0, pos0[:1] * 0,
                    jnp.ones((50, 1, 7), jnp.float32))
    bang = float(jnp.mean(jnp.abs(tr.vel[1:]) / limits.vel_max))
    ref50 = float(jnp.mean(jnp.abs(ref.vel[:50, 0]) / limits.vel_max))
    assert ref50 > bang


def test_convergence_and_first_reaching():
    from train.evaluate import convergence, first_reaching

    rows = [{"step": s, "wall_s": s / 10, "eval/episode_reward": r, "eval/avg_velocity": r / 100}
            for s, r in ((0, 10.0), (100, 50.0), (200, 87.0), (300, 88.5), (400, 90.0))]
    conv = convergence(rows)
    assert conv["step"] == 300  # gain 78.5 >= 0.98 * 80 = 78.4; 77 at step 200 is not
    assert first_reaching(rows, 0.87)["step"] == 200
    assert first_reaching(rows, 0.95) is None
    assert convergence(rows[:1]) is None
    flat = [dict(r, **{"eval/episode_reward": 5.0}) for r in rows]
    assert convergence(flat) is None


def test_device_put_replicated_shim():
    from train.compat import device_put_replicated, install_device_put_replicated

    tree = {"a": np.arange(3.0), "b": np.float32(2.0)}
    out = device_put_replicated(tree, jax.local_devices()[:1])
    assert out["a"].shape == (1, 3) and out["b"].shape == (1,)
    np.testing.assert_array_equal(np.asarray(out["a"][0]), tree["a"])
    with pytest.raises(ValueError, match="devices"):
        device_put_replicated(tree, [])
    had = hasattr(jax, "device_put_replicated")
    try:
        assert install_device_put_replicated() is (not had)
        assert jax.device_put_replicated is not None
        assert install_device_put_replicated() is False  # never replaces
    finally:
        if not had:
            del jax.device_put_replicated


def _compilations(caplog) -> list[str]:
    return [r.getMessage()[:80] for r in caplog.records if r.getMessage().startswith("Compiling")]


def test_replicated_state_and_the_epochs_outputs_share_one_compilation(caplog):
    """The shim's sharding is the one a brax pmap returns: a pmapped function
    applied to its own outputs again does not compile again (with a mesh axis
    of another name it did, and brax's training epoch compiled twice)."""
    from brax.training.agents.ppo import train as ppo_train

    from train.compat import PMAP_AXIS, device_put_replicated

    assert ppo_train._PMAP_AXIS_NAME == PMAP_AXIS
    double = jax.pmap(lambda x: 2.0 * x, axis_name=PMAP_AXIS)
    x = device_put_replicated(np.arange(3.0, dtype=np.float32), jax.local_devices())
    with jax.log_compiles(), caplog.at_level(logging.WARNING):
        double(double(double(x))).block_until_ready()
    assert len(_compilations(caplog)) == 1, _compilations(caplog)


def test_brax_evaluation_compiles_once(caplog):
    """With install_committed_evaluator, brax's Evaluator compiles its
    unroll once over three evaluations (twice without: the first donated
    state was uncommitted, the later ones committed)."""
    from brax import envs
    from brax.training import acting

    from train.compat import install_committed_evaluator

    class Constant(envs.Env):  # every field keeps its dtype from reset to step
        observation_size, action_size, backend = 2, 1, "none"

        def reset(self, rng):
            zero = jnp.zeros((), jnp.float32)
            return envs.State(None, jnp.zeros(2, jnp.float32), zero, zero, {}, {})

        def step(self, state, action):
            return state.replace(obs=state.obs + action.sum(), reward=action.sum())

    install_committed_evaluator()
    assert install_committed_evaluator() is False  # installed once
    env = envs.training.wrap(Constant(), episode_length=4)

    def make_policy(params):
        return lambda obs, key: (params * jnp.ones((obs.shape[0], 1), jnp.float32), {})

    with jax.enable_x64(False):  # brax's wrappers mix dtypes under float64
        evaluator = acting.Evaluator(env, make_policy, num_eval_envs=2, episode_length=4,
                                     action_repeat=1, key=jax.random.PRNGKey(0))
        params = jax.device_put(jnp.float32(0.5), jax.local_devices()[0])  # as brax's
        with jax.log_compiles(), caplog.at_level(logging.WARNING):
            for _ in range(3):
                evaluator.run_evaluation(params, {})
    assert evaluator._generate_eval_unroll._cache_size() == 1, _compilations(caplog)


def test_config_validation_names_the_field():
    from train.presets import PRESETS, discounting
    from train.runner import RunConfig

    with pytest.raises(ValueError, match="freq"):
        RunConfig.create("velocity_max", -1.0, "safe")
    with pytest.raises(ValueError, match="preset"):
        RunConfig.create("velocity_max", 20.0, "safe", preset="nope")
    # Preset overrides, each with the text its error must name.
    for overrides, field in (
            ({"num_envs": 3}, "num_envs"),
            ({"lr": 1.0}, "unknown field"),
            ({"action_distribution": "beta"}, "preset.action_distribution"),
            ({"learning_rate_schedule": "cosine"}, "preset.learning_rate_schedule"),
            ({"init_noise_std": 0}, "preset.init_noise_std"),
            ({"policy_architecture": "transformer"}, "preset.policy_architecture"),
            ({"observation_std_min": 0.0}, "preset.observation_std_min"),
            ({"prior_noise_std": 0.1}, "preset.prior_noise_std applies only"),
            ({"policy_architecture": "prior_residual", "prior_noise_std": 0.001},
             "preset.prior_noise_std must be > 0.001"),
            ({"policy_architecture": "per_joint", "action_distribution": "normal"},
             "preset.action_distribution 'tanh_normal'")):
        with pytest.raises(ValueError, match=field):
            RunConfig.create("velocity_max", 20.0, "safe", preset_overrides=overrides)
    with pytest.raises(ValueError, match="ball_on_plate_in_place"):
        RunConfig.create("ball_on_plate_in_place", 20.0, "safe",
                         preset_overrides={"policy_architecture": "per_joint"})
    with pytest.raises(ValueError, match="'prior_residual' needs a task"):
        RunConfig.create("velocity_max", 20.0, "safe",
                         preset_overrides={"policy_architecture": "prior_residual"})
    p = PRESETS["paper"]
    # Same horizon in seconds: gamma_240 ** 12 == gamma_20.
    assert discounting(p, 240.0) ** 12 == pytest.approx(discounting(p, 20.0), rel=1e-12)


# The smoke preset must visibly learn (it is the README's main job): measured on
# the 2-core CPU, the deterministic policy's average velocity rose from 0.30 to
# 0.872 in 1.2M steps (0.855 with the rate held; earlier settings 0.76-0.83);
# random actions give 0.41.
SMOKE_MIN_GAIN = 0.3


@pytest.mark.slow
def test_smoke_preset_learns(tmp_path):
    out = tmp_path / "smoke"
    proc = subprocess.run([sys.executable, "-m", "train", "--preset", "smoke", "--out",
                           str(out), "--no-progress"], cwd=ROOT, env=_env(1),
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["eval/avg_velocity"] >= rows[0]["eval/avg_velocity"] + SMOKE_MIN_GAIN


def test_cpu_fusion_flag_only_where_xla_knows_it(monkeypatch):
    from jaxsafe import xla_flags

    for version, expected in (((0, 10), True), ((0, 6), False), ((0, 11), False),
                              (None, False)):
        monkeypatch.setattr(xla_flags, "_jaxlib_version", lambda v=version: v)
        monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
        flags = xla_flags.add_cpu_fusion_flag("--xla_force_host_platform_device_count=4")
        assert (xla_flags.FLAG in flags) is expected
        assert flags.count("xla_force_host_platform_device_count") == 1  # not repeated
    monkeypatch.setattr(xla_flags, "_jaxlib_version", lambda: (0, 10))
    monkeypatch.setattr(xla_flags, "_has_avx512", lambda: False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    assert xla_flags.add_cpu_fusion_flag() == "--xla_cpu_use_fusion_emitters=true"
    # The vector width only with AVX-512, and never over the user's own choice.
    monkeypatch.setattr(xla_flags, "_has_avx512", lambda: True)
    assert xla_flags.VECTOR_FLAG in xla_flags.add_cpu_fusion_flag()
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_prefer_vector_width=256")
    assert xla_flags.VECTOR_FLAG not in xla_flags.add_cpu_fusion_flag()


@pytest.mark.parametrize("distribution", ["tanh_normal", "normal"])
def test_preset_action_distribution_builds_brax_policy(distribution):
    from train.networks import make_ppo_networks
    from train.presets import PRESETS, network_kwargs

    preset = PRESETS["smoke"].replace(action_distribution=distribution, init_noise_std=0.5)
    net = make_ppo_networks(5, 3, **network_kwargs(preset))
    params = net.policy_network.init(jax.random.PRNGKey(0))
    logits = net.policy_network.apply(None, params, jnp.ones((2, 5)))
    dist = net.parametric_action_distribution.create_dist(logits)
    scale = np.asarray(dist.scale)
    assert np.all(scale > 0)
    if distribution == "normal":  # one parameter per action, starting at the preset's value
        np.testing.assert_allclose(scale, 0.5, rtol=1e-6)
    # tanh_normal squashes into (-1, 1); normal does not (the env clips).
    act = net.parametric_action_distribution.postprocess(jnp.full((3,), 2.0))
    assert (float(act[0]) < 1.0) == (distribution == "tanh_normal")


def test_per_joint_policy_acts_on_each_joint_from_its_own_entries():
    from train.networks import make_ppo_networks, per_joint_layout
    from train.presets import PRESETS, network_kwargs

    n, blocks = 7, 5
    obs_size = blocks * n + 1  # velocity maximization's layout
    assert per_joint_layout(obs_size, n) == (blocks, 1)
    preset = PRESETS["smoke"].replace(policy_architecture="per_joint")
    net = make_ppo_networks(obs_size, n, **network_kwargs(preset))
    params = net.policy_network.init(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (4, obs_size))
    out = np.asarray(net.policy_network.apply(None, params, obs))
    assert out.shape == (4, 2 * n)
    # Joint 3's entries (one per block) move joint 3's location and scale only.
    moved = obs.at[:, 3 + n * np.arange(blocks)].add(0.7)
    delta = np.abs(np.asarray(net.policy_network.apply(None, params, moved)) - out)
    changed = delta.max(axis=0) > 0
    assert changed[3] and changed[3 + n] and changed.sum() == 2
    # The global entry (the episode fraction) reaches every joint.
    glob = np.abs(np.asarray(net.policy_network.apply(None, params, obs.at[:, -1].add(0.7)))
                  - out).max(axis=0)
    assert np.all(glob > 0)
    # Same weights for every joint: one hidden layer set, sized by the preset.
    kernels = [x.shape for x in jax.tree_util.tree_leaves(params) if x.ndim == 2]
    assert kernels[0] == (blocks + 1 + n, preset.policy_hidden[0]) and kernels[-1][1] == 2
    with pytest.raises(ValueError, match="cannot hold"):
        make_ppo_networks(5, n, **network_kwargs(preset))


def test_prior_residual_policy_starts_as_the_prior_and_learns_adaptations():
    from envs.ball_on_plate import OBS_SIZE, BallOnPlate
    from train.networks import PRIOR_CLIP, make_ppo_networks, prior_kwargs
    from train.presets import PRESETS, TANH_MIN_STD, network_kwargs

    n = 7
    env = BallOnPlate()
    preset = PRESETS["smoke"].replace(policy_architecture="prior_residual")
    net = make_ppo_networks(OBS_SIZE, n, **network_kwargs(preset),
                            **prior_kwargs(preset.policy_architecture, env))
    params = net.policy_network.init(jax.random.PRNGKey(0))
    obs = jax.random.uniform(jax.random.PRNGKey(1), (16, OBS_SIZE), minval=-1.0, maxval=1.0)
    out = np.asarray(net.policy_network.apply(None, params, obs))
    assert out.shape == (16, 2 * n)
    # Untrained, the deterministic action (tanh of the location) is the prior.
    prior = np.clip(np.asarray(env.prior_action(obs)), -PRIOR_CLIP, PRIOR_CLIP)
    np.testing.assert_allclose(np.tanh(out[:, :n]), prior, atol=1e-5)
    assert np.ptp(prior) > 0.5  # the check is not a constant
    # Any change of the last layer moves the action away from the prior.
    moved = jax.tree_util.tree_map(lambda x: x + 0.1, params)
    assert np.abs(np.asarray(net.policy_network.apply(None, moved, obs))[:, :n]
                  - out[:, :n]).max() > 1e-3
    # Untrained, brax's std (softplus(0) + 0.001) unless prior_noise_std sets it.
    scale = lambda o: jax.nn.softplus(o[:, n:]) + TANH_MIN_STD  # noqa: E731
    np.testing.assert_allclose(scale(out), np.log(2.0) + TANH_MIN_STD, rtol=1e-6)
    quiet = make_ppo_networks(OBS_SIZE, n, **network_kwargs(preset.replace(prior_noise_std=0.05)),
                              **prior_kwargs(preset.policy_architecture, env))
    out_q = np.asarray(quiet.policy_network.apply(None, params, obs))
    np.testing.assert_allclose(scale(out_q), 0.05, rtol=1e-5)
    np.testing.assert_array_equal(out_q[:, :n], out[:, :n])  # the same locations
    # Eager checks: a prior needs this architecture, and this architecture a prior.
    with pytest.raises(ValueError, match="prior_residual"):
        prior_kwargs("prior_residual", object())
    with pytest.raises(ValueError, match="policy_prior"):
        make_ppo_networks(OBS_SIZE, n, **network_kwargs(preset))
    with pytest.raises(ValueError, match="prior_noise_std"):
        make_ppo_networks(OBS_SIZE, n, **network_kwargs(preset.replace(
            policy_architecture="mlp", prior_noise_std=0.05)))


def test_observation_std_floor_keeps_near_constant_entries_finite_and_small():
    # Ball on plate's action-range ends sit at +-1 within ~4e-6: brax's own
    # floor (1e-6) turned a range narrowed near a limit into an input of 3e4.
    from brax.training.acme import running_statistics

    from train.networks import floored_preprocessor
    from train.presets import PRESETS

    batch = np.ones((256, 3), np.float32)
    batch[:, 0] += np.random.default_rng(0).normal(0, 4e-6, 256)  # near constant
    batch[:, 1] = np.random.default_rng(1).normal(0, 0.5, 256)    # informative
    stats = running_statistics.update(
        running_statistics.init_state(jax.ShapeDtypeStruct((3,), jnp.float32)),
        jnp.asarray(batch))
    narrowed = jnp.asarray([[0.88, 0.3, 1.0]], jnp.float32)
    brax_only = np.asarray(running_statistics.normalize(narrowed, stats))
    assert abs(brax_only[0, 0]) > 1e4  # the failure the floor is for
    std_min = PRESETS["smoke"].observation_std_min
    floored = np.asarray(floored_preprocessor(running_statistics.normalize, std_min)(
        narrowed, stats))
    assert abs(floored[0, 0]) <= 0.13 / std_min
    # An entry with a real spread is normalized exactly as brax does.
    assert floored[0, 1] == pytest.approx(brax_only[0, 1], rel=1e-6)
    # No floor: brax's normalizer unchanged.
    assert floored_preprocessor(running_statistics.normalize, None) \
        is running_statistics.normalize
