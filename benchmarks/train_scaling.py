"""Training throughput of brax PPO and of the safe-range kernel against the device count.

``python benchmarks/train_scaling.py [--devices 1,2,4,8] [--preset paper]
[--per-device-envs 1024] [--trajectories N] [--max-seconds S] [--tag NAME]``

For each device count N (at most the local devices; on a CPU-only host, N
forced host devices, ``--xla_force_host_platform_device_count``), in a fresh
subprocess: velocity_max, safe mode, 20 Hz, trained with the preset through
brax PPO's multi-device path on the first N local devices, with the same
per-device batch (``num_envs`` and ``batch_size`` both N times the preset's
per-device share). Reported: steady environment steps per second (median of
brax's per-epoch ``training/sps`` after the first epoch, which compiles),
wall-clock of the whole run with compilation, the first evaluation reaching
an average velocity of 0.90 (step and wall-clock, if reached), and the
efficiency ``sps(N) / (N sps(1))``. In the parent, the safe-range kernel
(``jaxsafe.safe_acceleration_range``, float32, 20 Hz iiwa states from
random rollouts) is timed with its batch sharded over the N devices (the
same per-device batch), joint evaluations per second and efficiency.

Writes ``benchmarks/results/train_scaling_<tag>.json`` and ``.md`` naming
the machine and the cards. On the 2-core CPU the forced host devices share
the same two cores: the table checks the code path, it does not measure
scaling.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
KERNEL_SECONDS = 0.5  # time each kernel configuration for at least this long
KERNEL_PER_DEVICE = 4096  # 7-joint states per device per kernel call
TARGET_VELOCITY = 0.90  # the issue's threshold for "time to average velocity"


def _force_host_devices(n: int) -> None:
    """On a CPU-only host, expose ``n`` host devices (must run before jax is imported)."""
    sys.path.insert(0, str(ROOT))
    from jaxsafe.xla_flags import add_cpu_fusion_flag

    add_cpu_fusion_flag(f"--xla_force_host_platform_device_count={n}")


def worker(args) -> int:
    """One training run on the first ``args.worker`` devices; prints a JSON line."""
    sys.path.insert(0, str(ROOT))
    from train.evaluate import _read_metrics, first_reaching
    from train.presets import get_preset
    from train.runner import RunConfig
    from train.runner import train as run_training

    n = args.worker
    base = get_preset(args.preset)
    per_dev_envs = args.per_device_envs or base.num_envs
    per_dev_batch = max(base.batch_size * per_dev_envs // base.num_envs, 1)
    overrides = {"num_envs": per_dev_envs * n, "batch_size": per_dev_batch * n}
    if args.trajectories is not None:
        overrides["trajectories"] = args.trajectories
    if args.max_seconds is not None:
        overrides["max_seconds"] = args.max_seconds
    config = RunConfig.create("velocity_max", 20.0, "safe", args.preset,
                              preset_overrides=overrides)
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "run"
        t0 = time.time()
        result = run_training(config, out, progress=False, max_devices=n)
        wall = time.time() - t0
        rows = _read_metrics(out)
    sps = [r["training/sps"] for r in rows if "training/sps" in r]
    steady = sps[1:] or sps
    first = first_reaching(rows, TARGET_VELOCITY)
    final = rows[-1].get("eval/avg_velocity") if rows else None
    print("RESULT " + json.dumps({
        "devices": n, "num_envs": overrides["num_envs"], "batch_size": overrides["batch_size"],
        "per_device_envs": per_dev_envs, "steps": result.step, "wall_s": wall,
        "sps_steady": statistics.median(steady) if steady else None, "sps_epochs": sps,
        "first_0.90": first, "final_avg_velocity": final,
        "device_kind": result.summary["segments"][-1]["devices"]["kind"]}))
    return 0


def kernel_throughput(n: int) -> float:
    """Joint evaluations/s of the safe range with the batch sharded over ``n`` devices."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    sys.path.insert(0, str(HERE))
    from throughput import reachable_states

    import jaxsafe as js

    freq, batch = 20.0, KERNEL_PER_DEVICE * n
    dt = np.float32(1.0 / freq)
    limits = js.JointLimits.iiwa7(1.0 / freq).astype(np.float32)
    states = reachable_states(freq, batch)
    mesh = Mesh(np.array(jax.local_devices()[:n]), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    p, v, a = (jax.device_put(jnp.asarray(np.resize(x, (batch, 7)), jnp.float32), sharding)
               for x in states)
    fn = jax.jit(lambda p, v, a: js.safe_acceleration_range(limits, dt, p, v, a))
    jax.block_until_ready(fn(p, v, a))
    calls, start = 0, time.perf_counter()
    while True:
        jax.block_until_ready(fn(p, v, a))
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= KERNEL_SECONDS and calls >= 3:
            return calls * batch * 7 / elapsed


def run_worker(n: int, args) -> dict:
    cmd = [sys.executable, __file__, "--worker", str(n), "--preset", args.preset]
    for flag, value in (("--per-device-envs", args.per_device_envs),
                        ("--trajectories", args.trajectories),
                        ("--max-seconds", args.max_seconds)):
        if value is not None:
            cmd += [flag, str(value)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=os.environ.copy())
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"worker for {n} devices failed ({proc.returncode}):\n"
                           f"{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def _fmt(x, spec):
    return "-" if x is None else format(x, spec)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--devices", default="1,2,4,8")
    p.add_argument("--preset", default="paper")
    p.add_argument("--per-device-envs", type=int, default=None,
                   help="environments per device (default: the preset's num_envs)")
    p.add_argument("--trajectories", type=int, default=None, help="override the budget")
    p.add_argument("--max-seconds", type=float, default=None, help="override the wall budget")
    p.add_argument("--tag", default=None)
    p.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    counts = sorted({int(c) for c in args.devices.split(",")})
    if args.worker is not None:
        _force_host_devices(args.worker)
        return worker(args)
    _force_host_devices(max(counts))
    import jax

    sys.path.insert(0, str(HERE))
    from throughput import machine

    available = jax.local_device_count()
    counts = [c for c in counts if c <= available]
    info = machine()
    info["local_devices"] = available
    info["cards"] = sorted({getattr(d, "device_kind", str(d)) for d in jax.local_devices()})
    rows = []
    for n in counts:
        row = run_worker(n, args)
        row["kernel_joint_evals_per_s"] = kernel_throughput(n)
        rows.append(row)
        print(json.dumps({k: row[k] for k in ("devices", "sps_steady", "wall_s",
                                              "kernel_joint_evals_per_s")}), flush=True)
    base = next((r for r in rows if r["devices"] == 1), None)
    for r in rows:
        n = r["devices"]
        r["efficiency"] = (r["sps_steady"] / (n * base["sps_steady"])
                           if base and base["sps_steady"] and r["sps_steady"] else None)
        r["kernel_efficiency"] = (r["kernel_joint_evals_per_s"]
                                  / (n * base["kernel_joint_evals_per_s"]) if base else None)
    tag = args.tag or f"{info['platform']}_{info['device']}".replace(" ", "_").replace("/", "_")
    lines = ["# Training scaling: brax PPO, velocity_max safe 20 Hz, same per-device batch", "",
             f"Machine: {info}", "",
             f"Preset `{args.preset}`; per-device environments "
             f"{rows[0]['per_device_envs'] if rows else '-'}; kernel batch "
             f"{KERNEL_PER_DEVICE} states x 7 joints per device (float32).", "",
             "| devices | env steps/s (steady) | efficiency | run wall-clock (s, with compile) "
             "| first avg vel >= 0.90 (step / s) | final avg vel | kernel joint evals/s "
             "| kernel efficiency |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        first = r["first_0.90"]
        reach = "not reached" if first is None else f"{first['step']} / {first['wall_s']:.0f}"
        lines.append(f"| {r['devices']} | {_fmt(r['sps_steady'], '.3e')} | "
                     f"{_fmt(r['efficiency'], '.2f')} | {r['wall_s']:.0f} | {reach} | "
                     f"{_fmt(r['final_avg_velocity'], '.3f')} | "
                     f"{r['kernel_joint_evals_per_s']:.3e} | "
                     f"{_fmt(r['kernel_efficiency'], '.2f')} |")
    if info["platform"] == "cpu":
        lines += ["", "CPU: forced host devices share the same cores; this checks the "
                  "multi-device code path, it does not measure scaling."]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"train_scaling_{tag}.md").write_text(text)
    (RESULTS / f"train_scaling_{tag}.json").write_text(
        json.dumps({"machine": info, "preset": args.preset, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
