"""MJX environments: the model, the tracking arm, ball on plate, the baseline.

MJX compiles slowly on CPU (about a minute per environment and mode here), so
CI runs one short compiled rollout per environment in ``penalty_hard`` mode
(the setpoint logic of ``safe`` mode is covered by test_envs_velocity.py; the
range does not change what the simulator does), and the 1000-episode checks in
``safe`` mode are ``slow``.
"""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
import jaxsafe as js
from envs.ball_on_plate import (
    HOME_QPOS,
    TURNING_JOINTS,
    default_config,
    episode_outcome,
    hold_still_policy,
    level_plate_policy,
    no_adaptations_policy,
    reference_state,
    sample_reference,
)
from envs.base import IIWA7_XML, N_ARM, ArmSimulator
from envs.rollout import episodes
from envs.setpoints import normalized

# The arm's servos track random setpoints at 20 Hz to within this (rad); measured
# 0.036 rad worst over 1000 episodes of 5 s (the slow test), 0.009 mean: the PD
# servo lags by about acc / kp (up to 15 / 2000 rad) plus the jerk's transients.
TRACKING_BOUND = 0.05
# The no-adaptations baseline follows its reference to within this (rad): measured 8e-4.
BASELINE_DEVIATION = 0.01


def test_model_matches_limits_and_layout():
    model = mujoco.MjModel.from_xml_path(str(IIWA7_XML))
    limits = js.JointLimits.iiwa7(0.05)
    assert model.nq == 7 and model.nu == 7
    np.testing.assert_allclose(model.jnt_range[:, 0], limits.pos_min, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.jnt_range[:, 1], limits.pos_max, rtol=0, atol=1e-12)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.site("flange").xpos, [0, 0, 1.266], atol=1e-9)
    assert 19.0 < model.body_mass.sum() < 20.0
    # No contact pair involves the arm: its geoms have conaffinity 0, contype 2.
    arm = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0 or model.geom(g).name ==
           "link0"]
    assert all(model.geom_conaffinity[g] == 0 and model.geom_contype[g] == 2 for g in arm)


def test_physics_dt_is_validated():
    with pytest.raises(ValueError, match="physics_dt"):
        ArmSimulator(0.05, 1.0 / 120.0)
    with pytest.raises(ValueError, match="physics_dt"):
        ArmSimulator(0.05, 0.0035)
    assert ArmSimulator(0.05, 1.0 / 240.0).substeps == 12
    assert ArmSimulator(0.4, 1.0 / 480.0).substeps == 192
    with pytest.raises(ValueError, match="physics_dt"):
        envs.make("velocity_max", backend="mjx", freq=7.0)
    for field, value in [("variant", "in_air"), ("reference_freq", (0.5, 0.1)),
                         ("reference_amplitude", 2.0), ("reference_amplitude", (0.1, 0.2)),
                         ("reference_amplitude", (0.1,) * 6 + (-0.1,)),
                         ("backend", "kinematic"), ("prior", "hold_still")]:
        with pytest.raises(ValueError, match=field):
            envs.make("ball_on_plate", **{field: value})
    with pytest.raises(ValueError, match="variant"):
        envs.make("ball_on_plate_in_place", variant="on_plate")


def test_ball_on_plate_prior_is_the_configured_baseline():
    """Config ``prior``: the prior action of a "prior_residual" policy is the
    reference follower by default, the level-plate baseline on request: its
    turning joints follow the reference; its tilting joints hold still at the
    home pose and are pushed back there once they move."""
    n = N_ARM
    obs = jax.random.uniform(jax.random.PRNGKey(3), (16, 82), jnp.float32, -0.5, 0.5)
    obs = obs.at[:, 3 * n:4 * n].set(-1.0).at[:, 4 * n:5 * n].set(1.0)  # range +-acc_max
    default, level = envs.make("ball_on_plate"), envs.make("ball_on_plate", prior="level_plate")
    follow = no_adaptations_policy(default)
    hold = hold_still_policy(default)
    np.testing.assert_array_equal(np.asarray(default.prior_action(obs)),
                                  np.asarray(follow(None, obs)))
    np.testing.assert_array_equal(np.asarray(level.prior_action(obs)),
                                  np.asarray(level_plate_policy(level)(None, obs)))
    turning = list(TURNING_JOINTS)
    tilting = [j for j in range(n) if j not in TURNING_JOINTS]
    tilting_vel = [n + j for j in tilting]  # their entries of the velocity block
    np.testing.assert_array_equal(np.asarray(level.prior_action(obs))[:, turning],
                                  np.asarray(follow(None, obs))[:, turning])
    # Tilting joints at rest at the home pose: held still (action 0 here, up to
    # the rounding of the observation's normalization) ...
    lim = level.limits
    home = np.asarray(normalized(jnp.asarray(HOME_QPOS, jnp.float32), lim.pos_min, lim.pos_max))
    at_home = obs.at[:, tilting].set(home[tilting]).at[:, tilting_vel].set(0.0)
    np.testing.assert_allclose(np.asarray(level.prior_action(at_home))[:, tilting],
                               np.asarray(hold(None, at_home))[:, tilting], atol=1e-5)
    # ... and moving away from it: braked (hold still would keep the velocity).
    moving = at_home.at[:, tilting_vel].set(0.1)
    assert (np.asarray(level.prior_action(moving))[:, tilting] < -1e-3).all()
    np.testing.assert_allclose(np.asarray(hold(None, moving))[:, tilting], 0.0, atol=1e-6)


@functools.cache
def _velocity_runs():
    """The same random actions through the mjx and kinematic backends (8 envs, 0.5 s)."""
    out = {}
    for backend in ("mjx", "kinematic"):
        env = envs.make("velocity_max", backend=backend, action_mode="penalty_hard",
                        episode_seconds=0.5, init_pos_fraction=0.3)
        run = jax.jit(lambda key, env=env: episodes(env, key, 8, env.episode_length))
        out[backend] = (env, run(jax.random.PRNGKey(7)), run)
    return out


def test_velocity_mjx_tracks_setpoints_and_matches_kinematic():
    runs = _velocity_runs()
    env, ep, _ = runs["mjx"]
    _, kin, _ = runs["kinematic"]
    assert env.sim.substeps == 12 and env.backend == "mjx"
    # Identical setpoints and setpoint metrics: the backend only adds the physics.
    np.testing.assert_array_equal(np.asarray(ep.acc), np.asarray(kin.acc))
    for name in kin.metrics:
        np.testing.assert_array_equal(np.asarray(ep.metrics[name]), np.asarray(kin.metrics[name]))
    err = np.asarray(ep.metrics["tracking_error"])
    assert err.dtype == np.float32 and err.shape == (env.episode_length, 8)
    assert 0.0 < err.max() < TRACKING_BOUND
    qpos = np.asarray(ep.last.pipeline_state.physics.qpos)
    sp = np.asarray(ep.last.pipeline_state.setpoint.pos)
    assert np.abs(qpos - sp).max() < TRACKING_BOUND
    assert ep.last.obs.dtype == jnp.float32 and ep.last.obs.shape == (8, env.observation_size)


def test_velocity_mjx_deterministic():
    env, ep, run = _velocity_runs()["mjx"]
    again = run(jax.random.PRNGKey(7))
    np.testing.assert_array_equal(np.asarray(ep.last.pipeline_state.physics.qpos),
                                  np.asarray(again.last.pipeline_state.physics.qpos))


@functools.cache
def _ball_runs(variant):
    env = envs.make("ball_on_plate", variant=variant, action_mode="penalty_hard",
                    episode_seconds=2.5)
    run = jax.jit(lambda key: episodes(env, key, 8, env.episode_length,
                                       no_adaptations_policy(env)))
    return env, run(jax.random.PRNGKey(1))


# One compile costs about a minute on CI's CPU: CI checks "in_place", slow runs "on_plate".
@pytest.mark.parametrize("variant", ["in_place",
                                     pytest.param("on_plate", marks=pytest.mark.slow)])
def test_ball_on_plate_no_adaptations(variant):
    env, ep = _ball_runs(variant)
    m = {k: np.asarray(v) for k, v in ep.metrics.items()}
    assert ep.last.obs.shape == (8, env.observation_size) == (8, 82)
    assert np.isfinite(np.asarray(ep.last.obs)).all()
    for name, value in m.items():
        assert value.dtype == np.float32 and value.shape == (env.episode_length, 8), name
    # The baseline follows the reference closely and never breaks a limit ...
    assert m["reference_deviation"].max() < BASELINE_DEVIATION
    assert m["violation"].max() == 0.0 and m["tracking_failed"].max() == 0.0
    # ... the ball starts at rest on the plate's centre and then rolls away.
    first = ep.first.pipeline_state
    np.testing.assert_allclose(np.asarray(first.setpoint.pos), np.broadcast_to(HOME_QPOS, (8, 7)),
                               atol=1e-6)
    assert m["ball_distance"][0].max() < 0.01
    outcome = episode_outcome(m)
    assert outcome["balancing_error"] >= 0.75, outcome
    assert sum(outcome.values()) == pytest.approx(1.0)
    # A failure ends the episode; no failure is counted twice.
    failed = np.maximum(m["tracking_failed"], m["balancing_failed"])
    assert (failed.sum(axis=0) <= 1).all()
    assert (np.asarray(ep.last.done)[failed.max(axis=0) == 1] == 1).all()
    reward = np.asarray(ep.reward)
    assert (reward >= 0).all() and (reward <= 1).all()
    if variant == "on_plate":
        assert (m["balancing_failed"].max(axis=0) <= m["ball_off"].max(axis=0)).all()


# Holding still may pass at most this fraction of the default task's episodes:
# where joints 1 and 7 both stay within the tolerance, (0.1 / 0.4)^2 = 6.25%
# (binomial std over 2000 episodes 0.5%).
HOLD_STILL_PASS_MAX = 0.08


def test_default_task_is_not_passed_by_holding_still():
    """Ball on plate's defaults: the arm held at the home pose (where the
    plate is level and the ball stays; benchmarks/bop_baselines.py measures
    it with the physics) breaks the tracking tolerance in almost every
    episode, at the decision steps of 20 Hz and of 2.5 Hz alike, while the
    tilting joints (2 to 6) never need to leave it. With the defaults before
    session 29 (amplitude 0.1 rad everywhere, tolerance 0.25 rad) it never did."""
    cfg = default_config()
    keys = jax.random.split(jax.random.PRNGKey(29), 2000)

    def hold_still_deviation(key, dt, seconds, amplitude):
        ref = sample_reference(key, amplitude, cfg["reference_freq"])
        t = jnp.arange(1, round(seconds / dt) + 1, dtype=jnp.float32) * dt
        pos = jax.vmap(lambda ti: reference_state(ref, ti)[0])(t)
        return jnp.abs(pos - jnp.asarray(HOME_QPOS, jnp.float32)).max(axis=0)  # per joint

    def deviations(**episode):
        return np.asarray(jax.vmap(functools.partial(hold_still_deviation, **episode))(keys))

    for dt, seconds in [(0.05, cfg["episode_seconds"]), (0.4, 6.0)]:
        dev = deviations(dt=dt, seconds=seconds, amplitude=cfg["reference_amplitude"])
        passed = np.mean(dev.max(axis=1) <= cfg["tracking_tolerance"])
        assert 0.0 < passed <= HOLD_STILL_PASS_MAX, (dt, passed)
        assert (dev[:, 1:6] <= cfg["tracking_tolerance"]).all()
        assert (deviations(dt=dt, seconds=seconds, amplitude=0.1) <= 0.25).all()


@pytest.mark.slow
def test_velocity_mjx_safe_1000_episodes():
    env = envs.make("velocity_max", backend="mjx", init_pos_fraction=0.5)
    run = jax.jit(lambda key: episodes(env, key, 1000, env.episode_length))
    ep = run(jax.random.PRNGKey(2026))
    m = {k: np.asarray(v) for k, v in ep.metrics.items()}
    err = m["tracking_error"]
    print(f"\nmjx 20 Hz safe random, 1000 episodes: violation rate "
          f"{m['violation'].max(axis=0).mean():.4f}, tracking error max {err.max():.4f} rad, "
          f"mean {err.mean():.4f}, p99 {np.quantile(err, 0.99):.4f}")
    assert m["violation"].max() == 0.0
    assert err.max() < TRACKING_BOUND


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["in_place", "on_plate"])
def test_ball_on_plate_no_adaptations_1000_episodes(variant):
    env = envs.make("ball_on_plate", variant=variant)
    run = jax.jit(lambda key: episodes(env, key, 250, env.episode_length,
                                       no_adaptations_policy(env)))
    # 4 x 250 episodes: one call of 1000 hung in XLA:CPU here (all threads idle on futexes).
    parts = [run(jax.random.PRNGKey(2026 + i)).metrics for i in range(4)]
    m = {k: np.concatenate([np.asarray(p[k]) for p in parts], axis=1) for k in parts[0]}
    outcome = episode_outcome(m)
    print(f"\nball_on_plate {variant} no adaptations, safe, 20 Hz, 1000 episodes: {outcome}, "
          f"tracking error max {m['tracking_error'].max():.4f} rad")
    assert m["violation"].max() == 0.0
    assert outcome["tracking_error"] == 0.0 and outcome["success"] < 0.1
