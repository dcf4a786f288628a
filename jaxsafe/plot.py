"""Plot a safe random trajectory like the paper's Fig. 5 (needs matplotlib).

``python -m jaxsafe.plot --freq 10 --seconds 5 --out trajectory.png`` rolls out
random actions for the 7 joints of the KUKA iiwa through the safe range and
draws, for one joint (``--joint``), position, velocity, acceleration and jerk
over continuous time, the safe acceleration range at each decision step, and
the limits. It also prints the worst continuous-time violation of every
limit over all joints (0 means none).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

# On CPU, jax >= 0.7 is much faster here without the fusion emitters
# (../shared/FACTS.md); set before jax runs (where XLA knows the flag).
from jaxsafe.xla_flags import add_cpu_fusion_flag  # noqa: E402

add_cpu_fusion_flag()

import jax  # noqa: E402

from jaxsafe.kinematics import interpolate  # noqa: E402
from jaxsafe.limits import JointLimits  # noqa: E402
from jaxsafe.rollout import Trajectory, rollout  # noqa: E402
from jaxsafe.violations import trajectory_violations  # noqa: E402

__all__ = ["random_trajectory", "plot_trajectory", "main"]

SAMPLES_PER_INTERVAL = 20  # drawing resolution only; safety is checked exactly


def random_trajectory(freq: float, seconds: float, seed: int = 0) -> tuple[JointLimits, Trajectory]:
    """Random actions in [-1, 1] for the iiwa from rest at 0, float64."""
    jax.config.update("jax_enable_x64", True)
    dt = 1.0 / freq
    limits = JointLimits.iiwa7(dt)
    steps = max(int(round(seconds * freq)), 1)
    acts = jax.random.uniform(jax.random.PRNGKey(seed), (steps, 7), jax.numpy.float64, -1.0, 1.0)
    zero = np.zeros(7)
    return limits, rollout(limits, dt, zero, zero, zero, acts)


def plot_trajectory(limits: JointLimits, traj: Trajectory, dt: float, joint: int, path: str):
    """Write the four-panel figure for one joint to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p, v, a = (np.asarray(x)[:, joint] for x in (traj.pos, traj.vel, traj.acc))
    lo, hi = np.asarray(traj.acc_lo)[:, joint], np.asarray(traj.acc_hi)[:, joint]
    steps = len(lo)
    tau = np.linspace(0.0, dt, SAMPLES_PER_INTERVAL, endpoint=False)
    t_fine, p_fine, v_fine = [], [], []
    for k in range(steps):
        pk, vk, _ = interpolate(p[k], v[k], a[k], a[k + 1], dt, tau)
        t_fine.append(k * dt + tau)
        p_fine.append(np.asarray(pk))
        v_fine.append(np.asarray(vk))
    t_fine, p_fine, v_fine = map(np.concatenate, (t_fine, p_fine, v_fine))
    t_steps = np.arange(steps + 1) * dt
    jerk = np.diff(a) / dt

    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    panels = [
        (axes[0], "position [rad]", "pos"),
        (axes[1], "velocity [rad/s]", "vel"),
        (axes[2], "acceleration [rad/s$^2$]", "acc"),
        (axes[3], "jerk [rad/s$^3$]", "jerk"),
    ]
    axes[0].plot(t_fine, p_fine, color="C0")
    axes[1].plot(t_fine, v_fine, color="C0")
    axes[2].plot(t_steps, a, color="C0", label="setpoints (linear between)")
    for k in range(steps):
        axes[2].plot([t_steps[k + 1]] * 2, [lo[k], hi[k]], color="C2", lw=1.5, ls=":")
    axes[2].plot([], [], color="C2", ls=":", label="safe range")
    axes[2].legend(loc="upper right", fontsize=8)
    axes[3].step(t_steps[:-1], jerk, where="post", color="C0")
    for ax, label, field in panels:
        for bound in (getattr(limits, f"{field}_min"), getattr(limits, f"{field}_max")):
            ax.axhline(float(np.asarray(bound)[joint]), color="C3", lw=1, ls="--")
        ax.set_ylabel(label)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"iiwa joint {joint + 1}, random actions, {1.0 / dt:g} Hz")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m jaxsafe.plot", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--freq", type=float, default=10.0, help="prediction frequency (Hz)")
    parser.add_argument("--seconds", type=float, default=5.0, help="trajectory duration (s)")
    parser.add_argument("--joint", type=int, default=1, help="joint to draw, 1..7")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="trajectory.png", help="output PNG path")
    args = parser.parse_args(argv)
    if not (args.freq > 0 and np.isfinite(args.freq)):
        parser.error("--freq must be a positive number")
    if not 1 <= args.joint <= 7:
        parser.error("--joint must be in 1..7")
    if not args.seconds > 0:
        parser.error("--seconds must be > 0")
    dt = 1.0 / args.freq
    limits, traj = random_trajectory(args.freq, args.seconds, args.seed)
    worst = trajectory_violations(limits, dt, traj.pos[0], traj.vel[0], traj.acc[0], traj.acc[1:])
    plot_trajectory(limits, traj, dt, args.joint - 1, args.out)
    print(f"{len(traj.acc_lo)} decision steps at {args.freq:g} Hz, 7 joints -> {args.out}")
    print("worst continuous-time violation (fraction of span): " + ", ".join(
        f"{name} {float(np.max(getattr(worst, name))):.1e}" for name in worst._fields))
    flagged = int(np.sum(np.asarray(traj.status) != 0))
    print(f"flagged states: {flagged}")
    return 0 if flagged == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
