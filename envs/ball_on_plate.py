"""Ball on plate (paper V-A.2): follow a reference roughly while balancing a ball.

A square plate is fixed to the iiwa's flange and a free ball starts at rest
at the plate's centre. The setpoints come from the policy as in every
environment here (:mod:`envs.setpoints`); the simulated arm tracks them
(:mod:`envs.base`). Two variants, which differ in the reward only:

* ``"in_place"``: keep the ball near its start on the plate;
* ``"on_plate"``: keep the ball on the plate.

Reference trajectory (generated per episode at reset, closed form): from the
home pose ``HOME_QPOS`` (plate level, 0.59 m in front of the base at 0.77 m),
each joint moves by ``A_j (1 - cos(w_j t)) / 2`` with amplitude ``A_j``
uniform in ``+-reference_amplitude[j]`` rad (one number: the same for every
joint) and ``w_j = 2 pi f_j``, ``f_j`` uniform in ``reference_freq`` Hz. It
starts at rest at the home pose. Joints 2, 4 and 6 pitch the plate and 3 and 5
roll it, so following the reference exactly lets the ball roll (the
``no_adaptations`` baseline, :func:`no_adaptations_policy`); joints 1 and 7
turn it without tilting it (1 about the base, carrying the plate sideways).

The defaults (``REFERENCE_AMPLITUDE``, ``TRACKING_TOLERANCE``) make the
policy-free baselines fail, "in place" at least, and leave room to balance
(measured with ``benchmarks/bop_baselines.py``):

* following the reference lets the ball roll off;
* holding still at the home pose (:func:`hold_still_policy`) keeps the plate
  level but breaks the tracking tolerance wherever joint 1's or 7's
  reference moves farther than it (all but about (0.1 / 0.4)^2 = 6% of the
  episodes);
* the tilting joints' amplitude equals the tolerance, so a policy may always
  hold those at the home pose and the plate level; but joint 1's motion
  carries the plate up to 0.24 m sideways (0.59 m x 0.4 rad), and on a level
  plate a rolling ball lags 5/7 of that (up to 0.17 m, more than the plate's
  half side). So keeping the plate level (:func:`level_plate_policy`) fails
  "in place" in 85% of the episodes at 20 Hz, but "on plate" in only 12%:
  that variant asks for little balancing beyond a level plate.

Until session 29 every joint's amplitude was 0.1 rad and the tolerance
0.25 rad: holding still succeeded in every episode at 20 Hz, "in place" and
"on plate" alike, so a success rate said nothing of balancing.

Episode criteria (Table III), checked at every decision step:

* tracking error: a setpoint joint position deviates from the reference by
  more than ``tracking_tolerance`` rad;
* balancing error: ``"in_place"``: the ball's centre moved more than
  ``in_place_tolerance`` m from its start, in the plate's plane;
  ``"on_plate"``: the ball left the plate (its centre beyond an edge or below
  the plate's top surface);
* success: neither happened during the episode.

The first failure ends the episode (``done = 1``); its kind is in the
metrics ``tracking_failed`` / ``balancing_failed`` (both 0 until then).
:func:`episode_outcome` classifies whole episodes.

Reward per step, in [0, 1]: ``(balance + 0.5 track) / 1.5`` with ``track =
1 - min(dev / tracking_tolerance, 1)`` for the largest reference deviation
``dev``, ``balance = 1 - min(d / in_place_tolerance, 1)`` for the ball's
distance ``d`` from its start (``"in_place"``) or 1 while the ball is on the
plate (``"on_plate"``); 0 at the failing step. Penalty modes shape it as in
:func:`envs.velocity_max.reward`.

Observation (``observation_size = 82``), float32, in order: setpoint position,
velocity, acceleration (normalized, 21); the action's range ``acc_lo / acc_max``,
``acc_hi / acc_max`` (14); the reference's position, velocity, acceleration
now and at the next decision step (normalized, 42); the ball's position on
the plate (x, y over the plate's half size) and its velocity in the plate
frame (m/s) (4); the elapsed fraction of the episode (1).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

import jaxsafe as js
from envs import config as cfgmod
from envs.base import IIWA7_XML, N_ARM, ArmSimulator
from envs.setpoints import (
    ACTION_MODES,
    SetpointState,
    action_range,
    advance,
    float32_limits,
    normalized,
    rest_state,
    soft_penalty_factor,
    solver_of,
)
from envs.velocity_max import reward as shaped_reward

__all__ = ["BallOnPlate", "default_config", "episode_outcome", "no_adaptations_policy",
           "hold_still_policy", "level_plate_policy", "sample_reference", "reference_state",
           "HOME_QPOS", "PRIORS", "TURNING_JOINTS", "VARIANTS"]

VARIANTS = ("in_place", "on_plate")
# Plate level (pitch q2 - q4 + q6 = 0; joint 4 turns about -y), elbow up, in front.
HOME_QPOS = (0.0, 0.5, 0.0, -1.2, 0.0, -1.7, 0.0)
PLATE_HALF = 0.15      # m, half the side of the square plate
PLATE_THICK = 0.005    # m, half the plate's thickness
BALL_RADIUS = 0.025    # m
BALL_MASS = 0.1        # kg
TRACK_WEIGHT = 0.5     # weight of the reference term against the balance term in the reward
# Reference amplitude per joint (rad; see the module docstring): the plate's
# turning joints 1 and 7 move 4 times as far as the tilting joints 2 to 6.
REFERENCE_AMPLITUDE = (0.4, 0.1, 0.1, 0.1, 0.1, 0.1, 0.4)
# Tracking tolerance (rad): the tilting joints' amplitude (they can always be
# held at the home pose) and a quarter of the turning joints' (holding those
# still fails in about 1 - 0.25^2 of the episodes).
TRACKING_TOLERANCE = 0.1
OBS_SIZE = 3 * N_ARM + 2 * N_ARM + 6 * N_ARM + 4 + 1

_ATTACH = f"""
                    <geom name="plate" type="box" size="{PLATE_HALF} {PLATE_HALF} {PLATE_THICK}"
                          pos="0 0 {PLATE_THICK}" contype="1" conaffinity="1" condim="3"
                          friction="1 0.005 0.0001" mass="0.3" rgba="0.2 0.4 0.8 1"/>
"""
_BALL = f"""
    <body name="ball" pos="0.6 0 0.8">
      <freejoint name="ball"/>
      <geom name="ball" type="sphere" size="{BALL_RADIUS}" mass="{BALL_MASS}" contype="1"
            conaffinity="1" condim="3" friction="1 0.005 0.0001" rgba="0.9 0.1 0.1 1"/>
    </body>
"""
# MJX's constraint solver: a few Newton iterations converge for one ball contact
# (the defaults, 100 and 50, cost much more per step for nothing here).
_SOLVER = '<option timestep="0.004166666666666667" integrator="implicitfast" iterations="4" ' \
          'ls_iterations="8"/>'


def model_xml() -> str:
    """The MJCF text: ``assets/iiwa7.xml`` with the plate on the flange and the ball."""
    text = IIWA7_XML.read_text()
    text = text.replace("<!-- flange attachments -->", _ATTACH.strip())
    text = text.replace("<!-- world attachments -->", _BALL.strip())
    return text.replace('<option timestep="0.004166666666666667" integrator="implicitfast"/>',
                        _SOLVER)


def default_config() -> dict[str, Any]:
    """Config fields and defaults (see the module docstring for their meaning).

    ``freq`` (Hz), ``episode_seconds`` (s), ``action_mode``, ``jerk_factor``,
    ``soft_threshold``, ``physics_dt`` (s), ``solver_unroll``, ``solver_compact`` as in
    :mod:`envs.velocity_max`;
    ``variant`` in ``VARIANTS``; ``backend`` only ``"mjx"``;
    ``reference_amplitude`` (rad, one number or 7), ``reference_freq`` (Hz, ``(lo, hi)``),
    ``tracking_tolerance`` (rad), ``in_place_tolerance`` (m),
    ``ball_start_offset`` (m, the ball starts uniform in ``+-offset`` around
    the centre); ``prior`` in ``PRIORS``, the baseline that
    :meth:`BallOnPlate.prior_action` gives a ``"prior_residual"`` policy.
    """
    return {
        "variant": "in_place",
        "freq": 20.0,
        "episode_seconds": 5.0,
        "action_mode": "safe",
        "jerk_factor": 1.0,
        "backend": "mjx",
        "soft_threshold": 0.5,
        "physics_dt": 1.0 / 240.0,
        "solver_unroll": None,
        "solver_compact": True,
        "reference_amplitude": REFERENCE_AMPLITUDE,
        "reference_freq": (0.1, 0.4),
        "tracking_tolerance": TRACKING_TOLERANCE,
        "in_place_tolerance": 0.05,
        "ball_start_offset": 0.0,
        "prior": "reference",
    }


class Reference(NamedTuple):
    """Per-episode reference parameters: amplitude ``amp`` (rad) and ``omega`` (rad/s), ``(7,)``."""

    amp: jnp.ndarray
    omega: jnp.ndarray


def _amplitudes(value) -> np.ndarray:
    """``reference_amplitude`` as 7 finite amplitudes > 0 (rad); one number is
    every joint's (``ValueError`` naming the field otherwise)."""
    values = value if isinstance(value, (tuple, list)) else [value]
    if (len(values) not in (1, N_ARM)
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                       and np.isfinite(x) and x > 0 for x in values)):
        raise ValueError(f"reference_amplitude must be one number > 0 or {N_ARM} of them "
                         f"(rad), got {value!r}")
    return np.broadcast_to(np.asarray(values, np.float64), (N_ARM,)).copy()


def _reset_keys(rng: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """A reset key split into its amplitude, frequency and ball-start keys."""
    return tuple(jax.random.split(rng, 3))


def sample_reference(rng: jax.Array, amplitude, freq: tuple[float, float]) -> Reference:
    """The reference :meth:`BallOnPlate.reset` draws from reset key ``rng``:
    ``A_j`` uniform in ``+-amplitude[j]`` (rad; one number or 7), ``f_j``
    uniform in ``freq`` (Hz), for the 7 joints."""
    k_amp, k_freq, _ = _reset_keys(rng)
    amp = jax.random.uniform(k_amp, (N_ARM,), jnp.float32, -1.0, 1.0)
    amp = amp * jnp.asarray(amplitude, jnp.float32)
    f = jax.random.uniform(k_freq, (N_ARM,), jnp.float32, *freq)
    return Reference(amp, 2.0 * jnp.pi * f)


def reference_state(ref: Reference, t):
    """Reference ``(pos, vel, acc)`` at time ``t`` (s), each ``(7,)``."""
    c, s = jnp.cos(ref.omega * t), jnp.sin(ref.omega * t)
    home = jnp.asarray(HOME_QPOS, jnp.float32)
    return (home + 0.5 * ref.amp * (1.0 - c), 0.5 * ref.amp * ref.omega * s,
            0.5 * ref.amp * ref.omega ** 2 * c)


class BallState(NamedTuple):
    """Everything that changes in an episode (see ``envs.velocity_max.EnvState``)."""

    setpoint: SetpointState
    acc_lo: jnp.ndarray
    acc_hi: jnp.ndarray
    status: jnp.ndarray
    step: jnp.ndarray
    physics: Any
    reference: Reference
    ball_start: jnp.ndarray   # (2,) m, in the plate frame
    failed: jnp.ndarray       # float32 scalar: 1 once a criterion failed


class BallOnPlate(Env):
    """The ball-on-plate task; see the module docstring. ``BallOnPlate(**overrides)``."""

    def __init__(self, **overrides):
        cfg = cfgmod.merge("ball_on_plate", default_config(), overrides)
        self.variant = cfgmod.check_choice(cfg, "variant", VARIANTS)
        self.prior = cfgmod.check_choice(cfg, "prior", PRIORS)
        self.freq = cfgmod.check_positive(cfg, "freq")
        self.dt = 1.0 / self.freq
        self.episode_length = cfgmod.whole_ratio(cfgmod.check_positive(cfg, "episode_seconds"),
                                                 self.dt, "episode_seconds")
        self.action_mode = cfgmod.check_choice(cfg, "action_mode", ACTION_MODES)
        self.jerk_factor = cfgmod.check_positive(cfg, "jerk_factor")
        self._backend = cfgmod.check_choice(cfg, "backend", ("mjx",))
        self.soft_threshold = cfgmod.check_fraction(cfg, "soft_threshold")
        physics_dt = cfgmod.check_positive(cfg, "physics_dt")
        self.solver = solver_of(cfg)
        self.reference_amplitude = _amplitudes(cfg["reference_amplitude"])
        fr = cfg["reference_freq"]
        if (not isinstance(fr, (tuple, list)) or len(fr) != 2
                or not all(isinstance(x, (int, float)) and np.isfinite(x) for x in fr)
                or not 0 < fr[0] <= fr[1]):
            raise ValueError(f"reference_freq must be (lo, hi) with 0 < lo <= hi, got {fr!r}")
        self.reference_freq = (float(fr[0]), float(fr[1]))
        self.tracking_tolerance = cfgmod.check_positive(cfg, "tracking_tolerance")
        self.in_place_tolerance = cfgmod.check_positive(cfg, "in_place_tolerance")
        self.ball_start_offset = cfgmod.check_fraction(cfg, "ball_start_offset")
        if self.ball_start_offset + BALL_RADIUS >= PLATE_HALF:
            raise ValueError("ball_start_offset must keep the ball on the plate")
        self.config = cfg
        self.limits = float32_limits(self.dt, self.jerk_factor)
        home = np.asarray(HOME_QPOS)
        lim_room = np.minimum(np.asarray(self.limits.pos_max) - home,
                              home - np.asarray(self.limits.pos_min))
        if (self.reference_amplitude >= lim_room).any():
            raise ValueError("reference_amplitude leaves the joint position limits")
        self._dt32 = jnp.float32(self.dt)
        self.sim = ArmSimulator(self.dt, physics_dt, model_xml())
        m = self.sim.model
        self._flange = m.body("flange").id
        self._ball_q = m.jnt_qposadr[m.joint("ball").id]
        self._ball_v = m.jnt_dofadr[m.joint("ball").id]
        self._plate_top = 2.0 * PLATE_THICK
        self._prior_policy = PRIOR_POLICIES[self.prior](self)  # needs limits and dt, set above

    # -- brax Env interface ---------------------------------------------------
    @property
    def observation_size(self) -> int:
        return OBS_SIZE

    @property
    def action_size(self) -> int:
        return N_ARM

    @property
    def backend(self) -> str:
        return self._backend

    @property
    def solver_unroll(self) -> bool | None:
        """Config field ``solver_unroll`` (the safe range's loop unrolled;
        ``None``: :class:`jaxsafe.Solver`'s default, resolved when it runs)."""
        return self.solver.unroll

    def reset(self, rng: jax.Array) -> State:
        ref = sample_reference(rng, self.reference_amplitude, self.reference_freq)
        k_ball = _reset_keys(rng)[2]
        setpoint = rest_state(jnp.asarray(HOME_QPOS, jnp.float32))
        data = self.sim.init(setpoint.pos)
        start = jax.random.uniform(k_ball, (2,), jnp.float32, -1.0, 1.0) * self.ball_start_offset
        local = jnp.concatenate([start, jnp.float32([self._plate_top + BALL_RADIUS])])
        world = data.xpos[self._flange] + data.xmat[self._flange] @ local.astype(data.qpos.dtype)
        qpos = data.qpos.at[self._ball_q:self._ball_q + 3].set(world)
        qpos = qpos.at[self._ball_q + 3:self._ball_q + 7].set(
            jnp.asarray([1, 0, 0, 0], data.qpos.dtype))
        data = self.sim.forward(data.replace(qpos=qpos))
        lo, hi, status = action_range(self.limits, self._dt32, setpoint, self.action_mode,
                                      solver=self.solver)
        bs = BallState(setpoint, lo, hi, status, jnp.int32(0), data, ref, start,
                       jnp.float32(0.0))
        zero = jnp.float32(0.0)
        metrics = {name: zero for name in (
            "velocity", "violation", "max_pos", "max_vel", "pos_vel_violation", "unsafe_state",
            "tracking_error", "reference_deviation", "ball_distance", "ball_off",
            "tracking_failed", "balancing_failed")}
        return State(pipeline_state=bs, obs=self._obs(bs), reward=zero, done=zero,
                     metrics=metrics, info={"step": bs.step, "setpoint": setpoint})

    def step(self, state: State, action: jax.Array) -> State:
        bs: BallState = state.pipeline_state
        new_sp, acc_next, report = advance(self.limits, self._dt32, bs.setpoint, bs.acc_lo,
                                           bs.acc_hi, bs.status, action)
        data, tracking = self.sim.track(bs.physics, bs.setpoint, acc_next)
        step = bs.step + 1
        q_ref, _, _ = reference_state(bs.reference, step.astype(jnp.float32) * self._dt32)
        dev = jnp.abs(new_sp.pos - q_ref).max()
        ball_xy, _, ball_z = self._ball_on_plate(data)
        dist = jnp.linalg.norm(ball_xy - bs.ball_start)
        off = (jnp.abs(ball_xy).max() > PLATE_HALF) | (ball_z < 0.0)
        balance_bad = off if self.variant == "on_plate" else (dist > self.in_place_tolerance) | off
        track_bad = dev > self.tracking_tolerance
        fresh = 1.0 - bs.failed  # metrics of failure count only at the first failing step
        tracking_failed = track_bad.astype(jnp.float32) * fresh
        balancing_failed = balance_bad.astype(jnp.float32) * fresh * (1.0 - tracking_failed)
        failed = jnp.maximum(bs.failed, jnp.maximum(tracking_failed, balancing_failed))

        track_term = 1.0 - jnp.minimum(dev / self.tracking_tolerance, 1.0)
        if self.variant == "in_place":
            balance_term = 1.0 - jnp.minimum(dist / self.in_place_tolerance, 1.0)
        else:
            balance_term = jnp.float32(1.0)
        base = (balance_term + TRACK_WEIGHT * track_term) / (1.0 + TRACK_WEIGHT)
        base = base * (1.0 - failed)
        soft = soft_penalty_factor(self.limits, new_sp, self.soft_threshold)
        r = shaped_reward(self.action_mode, report._replace(velocity=base), soft)

        lo, hi, status = action_range(self.limits, self._dt32, new_sp, self.action_mode,
                                      solver=self.solver)
        new = bs._replace(setpoint=new_sp, acc_lo=lo, acc_hi=hi, status=status, step=step,
                          physics=data, failed=failed)
        metrics = {"velocity": report.velocity, "violation": report.violation,
                   "max_pos": report.max_pos, "max_vel": report.max_vel,
                   "pos_vel_violation": report.pos_vel_violation,
                   "unsafe_state": report.unsafe_state, "tracking_error": tracking,
                   "reference_deviation": dev, "ball_distance": dist,
                   "ball_off": off.astype(jnp.float32), "tracking_failed": tracking_failed,
                   "balancing_failed": balancing_failed}
        info = dict(state.info)
        info.update(step=step, setpoint=new_sp)
        return state.replace(pipeline_state=new, obs=self._obs(new), reward=r,
                             done=jnp.maximum(state.done, failed), metrics=metrics, info=info)

    def prior_action(self, obs: jnp.ndarray) -> jnp.ndarray:
        """The baseline's action named by config ``prior``, ``(..., 7)`` in [-1, 1]:
        :func:`no_adaptations_policy`'s (``"reference"``) or
        :func:`level_plate_policy`'s (``"level_plate"``).

        The prior of a ``"prior_residual"`` policy (:mod:`train.networks`).
        """
        return self._prior_policy(None, obs)

    # -- helpers --------------------------------------------------------------
    def _ball_on_plate(self, data):
        """Ball centre ``(xy, v_xy, z)`` in the plate frame (m, m/s; z above the top)."""
        rot = data.xmat[self._flange]
        rel = rot.T @ (data.qpos[self._ball_q:self._ball_q + 3] - data.xpos[self._flange])
        vel = rot.T @ data.qvel[self._ball_v:self._ball_v + 3]
        f32 = lambda x: x.astype(jnp.float32)
        return f32(rel[:2]), f32(vel[:2]), f32(rel[2] - self._plate_top)

    def _obs(self, bs: BallState) -> jnp.ndarray:
        lim, sp = self.limits, bs.setpoint
        t = bs.step.astype(jnp.float32) * self._dt32
        now = reference_state(bs.reference, t)
        nxt = reference_state(bs.reference, t + self._dt32)
        ball_xy, ball_v, _ = self._ball_on_plate(bs.physics)
        norm = lambda p, v, a: [normalized(p, lim.pos_min, lim.pos_max),
                                normalized(v, lim.vel_min, lim.vel_max),
                                normalized(a, lim.acc_min, lim.acc_max)]
        frac = jnp.minimum(bs.step.astype(jnp.float32) / self.episode_length, 1.0)
        return jnp.concatenate([
            *norm(sp.pos, sp.vel, sp.acc), bs.acc_lo / lim.acc_max, bs.acc_hi / lim.acc_max,
            *norm(*now), *norm(*nxt), ball_xy / PLATE_HALF, ball_v, frac[None],
        ]).astype(jnp.float32)


def _action_for(lim, obs: jnp.ndarray, acc: jnp.ndarray) -> jnp.ndarray:
    """The action (clipped into ``[-1, 1]``) that maps onto setpoint ``acc``
    (rad/s^2, ``(..., 7)``) over the range in observation ``obs``."""
    lo = obs[..., 3 * N_ARM:4 * N_ARM] * lim.acc_max
    hi = obs[..., 4 * N_ARM:5 * N_ARM] * lim.acc_max
    return jnp.clip(js.acceleration_to_action(acc, lo, hi), -1.0, 1.0)


# Joints 1 and 7 turn the plate without tilting it (module docstring).
TURNING_JOINTS = (0, 6)
# The baselines' PD feedback gain (rad/s): w = min(FEEDBACK_OMEGA, FEEDBACK_STEP_FRACTION / dt)
# keeps the discrete feedback well damped at any frequency (w dt <= 0.5); at 20 Hz
# and above w = 10 rad/s, a 0.1 s time constant against the reference's periods
# of 2.5 s and more.
FEEDBACK_OMEGA = 10.0
FEEDBACK_STEP_FRACTION = 0.5


def _pd_policy(env: BallOnPlate, held: np.ndarray):
    """``policy(key, obs) -> action``: PD feedback toward a target, per joint.

    Joint ``j`` tracks the reference (decoded from the observation) where
    ``held[j]`` is False and the home pose at rest where it is True: the next
    setpoint is ``a = a_t + w^2 (q_t - q) + 2 w (v_t - v)`` with target
    ``(q_t, v_t)`` the reference's position and velocity now and ``a_t`` its
    acceleration at the next decision step, or ``(HOME_QPOS, 0, 0)`` where
    held; ``w = min(FEEDBACK_OMEGA, FEEDBACK_STEP_FRACTION / dt)``. Mapped onto
    the action's range.
    """
    lim = env.limits
    w = min(FEEDBACK_OMEGA, FEEDBACK_STEP_FRACTION / env.dt)
    n = N_ARM
    denorm = lambda x, lo, hi: 0.5 * (x * (hi - lo) + hi + lo)
    home = jnp.asarray(HOME_QPOS, jnp.float32)

    def policy(key, obs):
        del key
        q = denorm(obs[..., 0:n], lim.pos_min, lim.pos_max)
        v = denorm(obs[..., n:2 * n], lim.vel_min, lim.vel_max)
        q_ref = denorm(obs[..., 5 * n:6 * n], lim.pos_min, lim.pos_max)
        v_ref = denorm(obs[..., 6 * n:7 * n], lim.vel_min, lim.vel_max)
        a_next = denorm(obs[..., 10 * n:11 * n], lim.acc_min, lim.acc_max)
        q_t = jnp.where(held, home, q_ref)
        v_t, a_t = jnp.where(held, 0.0, v_ref), jnp.where(held, 0.0, a_next)
        target = a_t + w * w * (q_t - q) + 2.0 * w * (v_t - v)
        return _action_for(lim, obs, target)

    return policy


def no_adaptations_policy(env: BallOnPlate):
    """``policy(key, obs) -> action``: follow the reference only (Table III's baseline).

    :func:`_pd_policy` on every joint: the next setpoint is the reference's
    acceleration at the next decision step plus PD feedback on the current
    reference error. The ball is ignored.
    """
    return _pd_policy(env, np.zeros(N_ARM, bool))


def hold_still_policy(env: BallOnPlate):
    """``policy(key, obs) -> action``: hold the current setpoint still.

    The action that maps onto acceleration 0 (clipped into ``[-1, 1]``). From
    the rest state at reset the arm then stays at the home pose with the
    plate level, so the ball stays about where it is (on the held plate it
    drifted 4.9 cm in 5 s at 20 Hz, 7.1 cm in 6 s at 2.5 Hz); the episode
    fails on the tracking tolerance. A task where this succeeds does not need
    any balancing (see the module docstring).
    """
    lim = env.limits

    def policy(key, obs):
        del key
        return _action_for(lim, obs, jnp.zeros(obs.shape[:-1] + (N_ARM,), obs.dtype))

    return policy


def level_plate_policy(env: BallOnPlate):
    """``policy(key, obs) -> action``: :func:`_pd_policy` following the reference
    on the turning joints 1 and 7 and holding the tilting joints at the home
    pose: the plate stays level and turns with the reference. Where this
    succeeds, balancing needs no tilt.

    From the rest state at reset its tilting joints' setpoints are those of
    :func:`hold_still_policy` (the PD target is where they are); unlike
    holding still, the feedback brings them back after any other action, so
    as the prior of a ``"prior_residual"`` policy (config ``prior``) a
    residual's push on a joint decays instead of drifting on at the velocity
    it gave. The ball is another matter: it rolls on any tilt, and at 2.5 Hz
    exploration noise of std 0.001 around this policy already cuts its
    success "on plate" from 76.9% to 25.6%
    (``benchmarks/results/bop_baselines_cpu_noise_2p5.md``).
    """
    return _pd_policy(env, ~np.isin(np.arange(N_ARM), TURNING_JOINTS))


# Config ``prior``: the baseline policy a "prior_residual" policy adapts
# (BallOnPlate.prior_action), by name: following the reference or keeping the
# plate level. PRIORS, the field's choices, are its names.
PRIOR_POLICIES = {"reference": no_adaptations_policy, "level_plate": level_plate_policy}
PRIORS = tuple(PRIOR_POLICIES)


def episode_outcome(metrics: dict) -> dict:
    """Table III's fractions over episodes from per-step metrics ``(num_steps, num_envs)``.

    Returns ``{"success", "balancing_error", "tracking_error"}``, fractions of
    the episodes, summing to 1: an episode's kind is its first failure.
    """
    track = np.asarray(metrics["tracking_failed"]).max(axis=0) > 0
    balance = np.asarray(metrics["balancing_failed"]).max(axis=0) > 0
    return {"success": float(np.mean(~track & ~balance)),
            "balancing_error": float(np.mean(balance)),
            "tracking_error": float(np.mean(track))}
