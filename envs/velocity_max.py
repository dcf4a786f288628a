"""Velocity maximization on the KUKA iiwa 7 (paper V-A.1).

The reward of a decision step is the mean over the 7 joints of the normalized
absolute velocity ``|v| / v_max`` at the end of the interval; the optimal
policy swings each joint between its position limits. Episodes last
``episode_seconds`` (5 s in the paper); the environment itself never ends an
episode (``done`` stays 0): wrap it with brax's ``EpisodeWrapper`` using
:attr:`VelocityMax.episode_length` steps, as brax training does.

Backends:

* ``"kinematic"``: no physics; the setpoint trajectory is the robot state.
  Reward, violations and peaks depend on the setpoints only, so they are the
  same as with physics; fast on CPU.
* ``"mjx"``: the same setpoints tracked by the simulated arm
  (:mod:`envs.base`); adds the ``tracking_error`` metric.

Observation (``observation_size = 5 * 7 + 1``), all float32, in this order:
normalized setpoint position, velocity and acceleration (``x / x_max``); the
normalized range the next action maps onto (``acc_lo / acc_max``,
``acc_hi / acc_max``: it tells the policy where the limits bind, which the
state alone shows only through a complex function); the elapsed fraction of
the episode (the return left depends on it). In penalty modes the first two
can exceed 1 in magnitude (the state leaves the limits); they stay finite.

State: ``pipeline_state`` is an :class:`EnvState` and is the authority (brax's
``AutoResetWrapper`` resets ``pipeline_state`` and ``obs`` only); ``info``
mirrors the step count (``"step"``) and the setpoint state (``"setpoint"``)
after each step.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

from envs import config as cfgmod
from envs.setpoints import (
    ACTION_MODES,
    IntervalReport,
    SetpointState,
    action_range,
    advance,
    float32_limits,
    normalized,
    rest_state,
    soft_penalty_factor,
    solver_of,
)

__all__ = ["VelocityMax", "EnvState", "default_config", "reward"]

N_JOINTS = 7
BACKENDS = ("kinematic", "mjx")


def default_config() -> dict[str, Any]:
    """The configuration fields and their defaults.

    ``freq``: decision steps per second (Hz). ``episode_seconds``: episode
    duration (s); ``freq * episode_seconds`` must be whole. ``action_mode``:
    one of ``"safe"``, ``"penalty_soft"``, ``"penalty_hard"``. ``jerk_factor``:
    jerk limit ``jerk_factor * (acc_max - acc_min) / dt`` (> 0). ``backend``:
    ``"kinematic"`` or ``"mjx"``. ``soft_threshold``: fraction of the
    position / velocity limit above which the soft penalty starts (paper: 0.5).
    ``init_pos_fraction``: start at rest at positions uniform in
    ``+-init_pos_fraction * p_max`` (0 starts at zero, as the paper's optimal
    reference does). ``physics_dt``: simulation step (s) of the mjx backend,
    at most 1/240 s, ``1 / freq`` a whole multiple of it. ``solver_unroll``:
    the safe range's root finder unrolled (:func:`envs.setpoints.action_range`;
    the GPU's Pallas kernel ignores it). ``None``, the default, is
    :class:`jaxsafe.Solver`'s own: unrolled where XLA:CPU's fusion emitters
    are off (:func:`jaxsafe.xla_flags.fusion_emitters_off`, as train and the
    tests set them), rolled elsewhere, where the unrolled program does not
    finish (without the flag one step did not return within 180 s, jaxlib
    0.10.2, session 38; jaxlib 0.11's CPU has no such flag). Unrolled steps faster on
    CPU: the smoke preset ran about 3 400 steps/s rolled, alone on the 2-core
    CPU, and about 5 500 unrolled while sharing it with a test run (session
    22). False compiles faster inside brax's scans (142 against 283 s to the
    smoke run's first evaluation; the tests' tiny trainings, mostly compile,
    239 s against 342 s). ``solver_compact``: under brax's vmap, a solve
    per side over all environments, compacted from 1171 of them up (8192
    elements of 7 joints; :class:`jaxsafe.Solver`'s ``compact``; False is
    ``benchmarks/env_throughput.py --plain``'s peer).
    """
    return {
        "freq": 20.0,
        "episode_seconds": 5.0,
        "action_mode": "safe",
        "jerk_factor": 1.0,
        "backend": "kinematic",
        "soft_threshold": 0.5,
        "init_pos_fraction": 0.0,
        "physics_dt": 1.0 / 240.0,
        "solver_unroll": None,
        "solver_compact": True,
    }


class EnvState(NamedTuple):
    """Everything that changes during an episode (one environment).

    ``setpoint``: the setpoint at the current decision step. ``acc_lo``,
    ``acc_hi`` (rad/s^2, ``(7,)``) and ``status`` (int32 ``(7,)``): the range
    the next action maps onto, computed once per step. ``step``: decision
    steps taken (int32). ``physics``: the simulator's state (``mjx.Data``) or
    ``None`` for the kinematic backend.
    """

    setpoint: SetpointState
    acc_lo: jnp.ndarray
    acc_hi: jnp.ndarray
    status: jnp.ndarray
    step: jnp.ndarray
    physics: Any = None


def reward(mode: str, report: IntervalReport, soft_factor) -> jnp.ndarray:
    """The step's reward: ``report.velocity``, shaped by the penalty mode.

    ``"penalty_hard"``: 0 when the interval violated a position or velocity
    limit. ``"penalty_soft"``: multiplied by ``soft_factor``
    (:func:`envs.setpoints.soft_penalty_factor`).
    """
    if mode == "penalty_hard":
        return report.velocity * (1.0 - report.pos_vel_violation)
    if mode == "penalty_soft":
        return report.velocity * soft_factor
    return report.velocity


class VelocityMax(Env):
    """Velocity maximization with the iiwa's 7 joints; see the module docstring.

    ``VelocityMax(**overrides)`` validates the config eagerly (``ValueError``
    naming the field). ``reset`` and ``step`` act on one environment; use
    ``jax.vmap`` (or brax's wrappers) for many.
    """

    def __init__(self, **overrides):
        cfg = cfgmod.merge("velocity_max", default_config(), overrides)
        self.freq = cfgmod.check_positive(cfg, "freq")
        self.dt = 1.0 / self.freq
        episode_seconds = cfgmod.check_positive(cfg, "episode_seconds")
        self.episode_length = cfgmod.whole_ratio(episode_seconds, self.dt, "episode_seconds")
        self.action_mode = cfgmod.check_choice(cfg, "action_mode", ACTION_MODES)
        self.jerk_factor = cfgmod.check_positive(cfg, "jerk_factor")
        self._backend = cfgmod.check_choice(cfg, "backend", BACKENDS)
        self.soft_threshold = cfgmod.check_fraction(cfg, "soft_threshold")
        self.init_pos_fraction = cfgmod.check_fraction(cfg, "init_pos_fraction")
        physics_dt = cfgmod.check_positive(cfg, "physics_dt")
        self.solver = solver_of(cfg)
        self.config = cfg
        self.limits = float32_limits(self.dt, self.jerk_factor)
        self._dt32 = jnp.float32(self.dt)
        self.sim = None
        if self._backend == "mjx":
            from envs.base import ArmSimulator  # mujoco is only needed for this backend

            self.sim = ArmSimulator(self.dt, physics_dt)

    # -- brax Env interface ---------------------------------------------------
    @property
    def observation_size(self) -> int:
        return 5 * N_JOINTS + 1

    @property
    def action_size(self) -> int:
        return N_JOINTS

    @property
    def backend(self) -> str:
        return self._backend

    @property
    def solver_unroll(self) -> bool | None:
        """Config field ``solver_unroll`` (the safe range's loop unrolled;
        ``None``: :class:`jaxsafe.Solver`'s default, resolved when it runs)."""
        return self.solver.unroll

    def reset(self, rng: jax.Array) -> State:
        """Start at rest; positions uniform in ``+-init_pos_fraction * p_max``."""
        u = jax.random.uniform(rng, (N_JOINTS,), jnp.float32, -1.0, 1.0)
        pos0 = u * self.init_pos_fraction * self.limits.pos_max
        setpoint = rest_state(pos0)
        lo, hi, status = action_range(self.limits, self._dt32, setpoint, self.action_mode,
                                      solver=self.solver)
        physics = None if self.sim is None else self.sim.init(setpoint.pos)
        es = EnvState(setpoint, lo, hi, status, jnp.int32(0), physics)
        zero = jnp.float32(0.0)
        metrics = {"velocity": zero, "violation": zero, "max_pos": zero, "max_vel": zero,
                   "pos_vel_violation": zero, "unsafe_state": zero}
        if self.sim is not None:
            metrics["tracking_error"] = zero
        return State(pipeline_state=es, obs=self._obs(es), reward=zero, done=zero,
                     metrics=metrics, info=self._info(es))

    def step(self, state: State, action: jax.Array) -> State:
        es: EnvState = state.pipeline_state
        new_sp, acc_next, report = advance(self.limits, self._dt32, es.setpoint, es.acc_lo,
                                           es.acc_hi, es.status, action)
        metrics = {"velocity": report.velocity, "violation": report.violation,
                   "max_pos": report.max_pos, "max_vel": report.max_vel,
                   "pos_vel_violation": report.pos_vel_violation,
                   "unsafe_state": report.unsafe_state}
        physics = es.physics
        if self.sim is not None:
            physics, tracking = self.sim.track(physics, es.setpoint, acc_next)
            metrics["tracking_error"] = tracking
        lo, hi, status = action_range(self.limits, self._dt32, new_sp, self.action_mode,
                                      solver=self.solver)
        new = EnvState(new_sp, lo, hi, status, es.step + 1, physics)
        soft = soft_penalty_factor(self.limits, new_sp, self.soft_threshold)
        r = reward(self.action_mode, report, soft)
        info = dict(state.info)
        info.update(self._info(new))
        return state.replace(pipeline_state=new, obs=self._obs(new), reward=r,
                             metrics=metrics, info=info)

    # -- helpers --------------------------------------------------------------
    def _obs(self, es: EnvState) -> jnp.ndarray:
        lim, sp = self.limits, es.setpoint
        a_scale = lim.acc_max
        frac = jnp.minimum(es.step.astype(jnp.float32) / self.episode_length, 1.0)
        return jnp.concatenate([
            normalized(sp.pos, lim.pos_min, lim.pos_max),
            normalized(sp.vel, lim.vel_min, lim.vel_max),
            normalized(sp.acc, lim.acc_min, lim.acc_max),
            es.acc_lo / a_scale,
            es.acc_hi / a_scale,
            frac[None],
        ]).astype(jnp.float32)

    @staticmethod
    def _info(es: EnvState) -> dict:
        return {"step": es.step, "setpoint": es.setpoint}
