"""Environment throughput: decision steps/s and physics steps/s against the number of envs.

``python benchmarks/env_throughput.py [--envs 64,256] [--tasks all] [--freq 20] [--tag cpu]``

For each task and batch size, a jitted ``lax.scan`` of ``--steps`` decision
steps of ``jax.vmap(env.step)`` (random actions, float32, the training
setting) is timed after compilation. Physics steps are decision steps times
the substeps per decision (``1 / (freq * physics_dt)``, 12 at 20 Hz). The
peer, timed in the same run at the same batch sizes, is a bare
``mjx.step`` scan of the same MuJoCo model (no setpoints, ranges or
metrics): ``env / bare`` is the share of the raw simulator speed the
environment keeps. Prints a table and writes
``benchmarks/results/env_throughput_<tag>.json`` and ``.md`` with the machine.

Tasks: ``velocity_kinematic`` (no physics), ``velocity_mjx``,
``ball_on_plate`` (in place), all in ``safe`` mode.
GPU goals (issue 4, one H100): >= 2e6 physics steps/s for the arm at 8192
envs, >= 5e5 for ball on plate: ``--envs 1024,4096,8192,16384 --tag h100``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
import jax  # noqa: E402
from throughput import machine  # noqa: E402

# throughput.py turns float64 on for its own timings; environments train in float32.
jax.config.update("jax_enable_x64", False)
import jax.numpy as jnp  # noqa: E402
from mujoco import mjx  # noqa: E402

import envs  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
MIN_SECONDS = 1.0  # time each configuration for at least this long (after one warm call)
TASKS = {
    "velocity_kinematic": ("velocity_max", {"backend": "kinematic"}),
    "velocity_mjx": ("velocity_max", {"backend": "mjx"}),
    "ball_on_plate": ("ball_on_plate", {"variant": "in_place"}),
}


def _timed(fn, *args) -> tuple[float, float]:
    """``(compile_s, seconds per call)``: first call (compile + run), then repeats."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    calls, t0 = 0, time.perf_counter()
    while True:
        out = jax.block_until_ready(fn(*args))
        calls += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= MIN_SECONDS:
            del out
            return compile_s, elapsed / calls


def reset_batch(env, n: int):
    """``n`` environments just after reset (batched ``State``)."""
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))


def time_env(env, n: int, steps: int) -> dict:
    """Decision steps per second of ``n`` environments (and compile time)."""
    state = reset_batch(env, n)
    step = jax.vmap(env.step)

    @jax.jit
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (n, env.action_size), jnp.float32, -1.0, 1.0)
            return step(s, a), None

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    compile_s, per_call = _timed(run, state, jax.random.PRNGKey(1))
    return {"decision_steps_per_s": n * steps / per_call, "compile_s": compile_s}


def time_bare(env, n: int, steps: int) -> dict:
    """Physics steps per second of a bare ``mjx.step`` scan of ``env``'s model.

    It starts from the environments' reset states (the same contacts, e.g. the
    ball resting on the plate) and holds the servo targets there.
    """
    sim = env.sim
    data = reset_batch(env, n).pipeline_state.physics
    total = steps * sim.substeps

    @jax.jit
    def run(data):
        body = lambda d, _: (jax.vmap(lambda x: mjx.step(sim.mjx_model, x))(d), None)
        return jax.lax.scan(body, data, None, length=total)[0]

    compile_s, per_call = _timed(run, data)
    return {"physics_steps_per_s": n * total / per_call, "compile_s": compile_s}


def write_results(tag: str, info: dict, args, rows: list[dict]) -> str:
    """Write ``env_throughput_<tag>.md`` and ``.json``; return the markdown."""
    info = dict(info, loadavg_end=os.getloadavg())
    header = ("| task | envs | decision steps/s | physics steps/s | bare mjx.step physics steps/s "
              "| env / bare | compile s |")
    lines = [f"# Environment throughput ({tag})", "",
             f"Machine: {json.dumps(info)}", "",
             f"`python benchmarks/env_throughput.py --envs {args.envs} --tasks {args.tasks} "
             f"--freq {args.freq:g} --steps {args.steps}`; safe action mode, float32, "
             f"random actions; physics step 1/240 s.", "",
             f"Load average (1 min) {info['loadavg_start'][0]:.1f} at the start, "
             f"{info['loadavg_end'][0]:.1f} at the end, on {info['cores']} cores (this run "
             "alone keeps it near the core count; above it, other processes shared the "
             "machine and the absolute rates are low, the env / bare ratio less so).", "",
             header, "|---|---|---|---|---|---|---|"]
    for r in rows:
        bare, ratio, phys = "-", "-", "-"
        if "physics_steps_per_s" in r:
            phys = f"{r['physics_steps_per_s']:.4g}"
        if "bare_physics_steps_per_s" in r:
            bare = f"{r['bare_physics_steps_per_s']:.4g}"
            ratio = f"{r['env_over_bare']:.2f}"
        lines.append(
            f"| {r['task']} | {r['envs']} | {r['decision_steps_per_s']:.4g} | "
            f"{phys} | {bare} | {ratio} | {r['compile_s']:.0f} |")
    text = "\n".join(lines) + "\n"
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"env_throughput_{tag}.md").write_text(text)
    (RESULTS / f"env_throughput_{tag}.json").write_text(
        json.dumps({"machine": info, "args": vars(args), "rows": rows}, indent=2) + "\n")
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default="64,256", help="comma-separated batch sizes")
    parser.add_argument("--tasks", default="all", help=f"comma-separated of {list(TASKS)}")
    parser.add_argument("--freq", type=float, default=20.0, help="decision frequency (Hz)")
    parser.add_argument("--steps", type=int, default=10, help="decision steps per timed call")
    parser.add_argument("--tag", default=None, help="results file tag (default: platform)")
    parser.add_argument("--plain", action="store_true",
                        help="vmapped ranges without compaction (env config "
                             "solver_compact false), the peer of the default")
    args = parser.parse_args()
    batches = [int(x) for x in args.envs.split(",")]
    tasks = list(TASKS) if args.tasks == "all" else args.tasks.split(",")
    for t in tasks:
        if t not in TASKS:
            raise ValueError(f"tasks: unknown task {t!r}; known: {list(TASKS)}")
    info = machine()
    # Other processes on the machine distort the timings: the load is recorded with them.
    info["loadavg_start"] = os.getloadavg()
    tag = args.tag or info["platform"]
    rows = []
    for task in tasks:
        name, cfg = TASKS[task]
        env = envs.make(name, freq=args.freq, **cfg,
                        **({"solver_compact": False} if args.plain else {}))
        substeps = env.sim.substeps if env.sim is not None else 0
        for n in batches:
            row = {"task": task, "envs": n, "freq": args.freq, "substeps": substeps,
                   **time_env(env, n, args.steps)}
            if substeps:
                row["physics_steps_per_s"] = row["decision_steps_per_s"] * substeps
            if env.sim is not None:
                bare = time_bare(env, n, args.steps)
                row["bare_physics_steps_per_s"] = bare["physics_steps_per_s"]
                row["bare_compile_s"] = bare["compile_s"]
                row["env_over_bare"] = row["physics_steps_per_s"] / bare["physics_steps_per_s"]
            rows.append(row)
            print(json.dumps(row), flush=True)
            write_results(tag, info, args, rows)  # after every row: a hung run keeps its rows
    print(write_results(tag, info, args, rows))


if __name__ == "__main__":
    main()
