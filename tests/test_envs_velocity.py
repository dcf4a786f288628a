"""velocity_max with the kinematic backend: interface, determinism, safety, penalties.

Safety is checked twice: by the environment's own per-step metric and by
re-integrating the recorded float32 setpoints exactly in float64 with
``jaxsafe.trajectory_violations`` (continuous time, no sampling).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training

import envs
import jaxsafe as js
from envs.rollout import episodes
from envs.setpoints import VIOLATION_TOL, rest_state, soft_penalty_factor

METRICS = ("velocity", "violation", "max_pos", "max_vel")
FREQ = 20.0
EPISODES = 128  # CI; the slow test below runs 1000 per frequency


@functools.cache
def _env(**config):
    """The environment with the solver's loop rolled unless ``config`` says
    otherwise: these tests are mostly compile time, which the loop cuts
    (test_deterministic_per_key: 104 s against 188 s unrolled, session 22).
    Both loops are the same search; the unrolled one, the environments'
    default, is checked where the range is called directly (test_api,
    test_tightness, test_grad)."""
    return envs.make("velocity_max", **{"solver_unroll": False, **config})


def _policy(bang):
    """Uniform random actions, or (where ``bang``) their signs: the ends of the range."""

    def policy(key, obs):
        u = jax.random.uniform(key, (obs.shape[0], 7), jnp.float32, -1.0, 1.0)
        return jnp.where(bang, jnp.sign(u), u)

    return policy


@functools.cache
def _runner(mode: str, freq: float, num_envs: int = EPISODES):
    """``run(key, bang) -> Episodes`` of whole episodes, compiled once per mode and freq."""
    env = _env(action_mode=mode, freq=freq, init_pos_fraction=0.5)
    run = jax.jit(lambda key, bang: episodes(env, key, num_envs, env.episode_length,
                                             _policy(bang)))
    return env, run


def _exact_violations(env, ep):
    """Worst continuous-time violation per episode and limit kind, float64 (fraction of span)."""
    limits = env.limits.astype(np.float64)
    sp = ep.first.pipeline_state.setpoint
    pos0 = np.asarray(sp.pos, np.float64)
    v = js.trajectory_violations(limits, env.dt, pos0, 0.0, 0.0,
                                 np.asarray(ep.acc, np.float64))
    return {name: np.asarray(getattr(v, name)).max(axis=-1) for name in v._fields}


def test_registry_and_config_errors():
    assert "velocity_max" in envs.registered()
    with pytest.raises(ValueError, match="name"):
        envs.make("no_such_env")
    bad = [({"action_mode": "clip"}, "action_mode"), ({"freq": 0.0}, "freq"),
           ({"freq": float("nan")}, "freq"), ({"episode_seconds": 0.33}, "episode_seconds"),
           ({"backend": "bullet"}, "backend"), ({"soft_threshold": 1.0}, "soft_threshold"),
           ({"jerk_factor": -1.0}, "jerk_factor"), ({"init_pos_fraction": 1.0},
                                                    "init_pos_fraction"),
           ({"frequency": 20.0}, "frequency"), ({"freq": "20"}, "freq"),
           ({"solver_unroll": 1}, "solver_unroll"), ({"solver_unroll": "no"}, "solver_unroll"),
           ({"solver_compact": 0}, "solver_compact")]
    for overrides, field in bad:
        with pytest.raises(ValueError, match=field):
            envs.make("velocity_max", **overrides)
    # The default loop is the library's (unrolled where the CPU fusion flag is
    # in effect, as here; rolled where the unrolled program would not finish);
    # building an environment compiles nothing.
    assert envs.make("velocity_max").solver_unroll is None
    assert envs.make("velocity_max").solver == js.Solver(unroll=None, compact=True)
    assert envs.make("velocity_max", solver_unroll=None).solver.unroll is None
    assert envs.make("velocity_max", solver_compact=False).solver.compact is False
    env = _env(freq=240.0)
    assert env.episode_length == 1200 and env.action_size == 7
    assert env.backend == "kinematic" and env.observation_size == 36


def _check_4096(mode):
    env = _env(action_mode=mode)
    n = 4096
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.PRNGKey(0), n))
    for _ in range(2):
        state = step(state, jnp.zeros((n, 7), jnp.float32))
    assert state.obs.shape == (n, env.observation_size) and state.obs.dtype == jnp.float32
    assert state.reward.shape == (n,) and state.reward.dtype == jnp.float32
    assert state.done.shape == (n,) and state.done.dtype == jnp.float32
    for name in (*METRICS, "pos_vel_violation", "unsafe_state"):
        assert state.metrics[name].shape == (n,), name
        assert state.metrics[name].dtype == jnp.float32, name
    assert state.info["step"].dtype == jnp.int32
    np.testing.assert_array_equal(state.info["step"], 2)
    for x in state.info["setpoint"]:
        assert x.shape == (n, 7) and x.dtype == jnp.float32
    assert np.isfinite(np.asarray(state.obs)).all()


def test_jit_vmap_4096_shapes_and_dtypes():
    # Shapes and dtypes do not depend on the mode; penalty_hard compiles in seconds,
    # the safe range in about 25 s on the 2-core CI machine (run by the slow test below).
    _check_4096("penalty_hard")


@pytest.mark.slow
def test_jit_vmap_4096_safe():
    _check_4096("safe")


def test_deterministic_per_key():
    env, run = _runner("safe", FREQ)
    a = run(jax.random.PRNGKey(3), False)
    b = run(jax.random.PRNGKey(3), False)
    c = run(jax.random.PRNGKey(4), False)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a.acc), np.asarray(c.acc))
    # Different environments of one batch start apart (init_pos_fraction = 0.5).
    pos0 = np.asarray(a.first.pipeline_state.setpoint.pos)
    assert np.unique(pos0[:, 0]).size == pos0.shape[0]
    assert (np.abs(pos0) <= 0.5 * np.asarray(env.limits.pos_max) + 1e-6).all()


@pytest.mark.parametrize("policy_kind", ["random", "bang"])
def test_safe_mode_has_no_violations(policy_kind):
    env, run = _runner("safe", FREQ)
    ep = run(jax.random.PRNGKey(11), policy_kind == "bang")
    m = {k: np.asarray(v) for k, v in ep.metrics.items()}
    assert m["violation"].max() == 0.0 and m["unsafe_state"].max() == 0.0
    assert m["max_pos"].max() <= 1.0 + VIOLATION_TOL * 2
    assert m["max_vel"].max() <= 1.0 + VIOLATION_TOL * 2
    worst = _exact_violations(env, ep)
    for name, value in worst.items():
        assert value.max() <= VIOLATION_TOL, f"{name} violated by {value.max():.3e}"
    # The robot does move: random actions give a clearly non-zero mean velocity.
    assert m["velocity"].mean() > 0.2
    np.testing.assert_array_equal(np.asarray(ep.reward), m["velocity"])


@pytest.mark.parametrize("mode", ["penalty_soft", "penalty_hard"])
def test_penalty_modes_violate_and_metric_matches_exact_check(mode):
    env, run = _runner(mode, FREQ)
    ep = run(jax.random.PRNGKey(5), False)
    m = {k: np.asarray(v) for k, v in ep.metrics.items()}
    per_episode = m["violation"].max(axis=0)
    assert per_episode.mean() > 0.5, "random actions should break limits in most episodes"
    worst = _exact_violations(env, ep)
    exact = np.maximum(worst["pos"], worst["vel"])
    # Each episode the metric flags has an exact violation, and vice versa (away from the tol).
    assert (exact[per_episode == 1.0] > 0.5 * VIOLATION_TOL).all()
    assert (per_episode[exact > 2.0 * VIOLATION_TOL] == 1.0).all()
    assert m["max_pos"].max() > 1.0 and np.isfinite(np.asarray(ep.last.obs)).all()
    reward = np.asarray(ep.reward)
    if mode == "penalty_hard":
        assert (reward[m["pos_vel_violation"] == 1.0] == 0.0).all()
        np.testing.assert_array_equal(reward[m["pos_vel_violation"] == 0.0],
                                      m["velocity"][m["pos_vel_violation"] == 0.0])
    else:
        assert (reward <= m["velocity"]).all() and (reward < m["velocity"]).any()


def test_soft_penalty_factor_shape():
    env = _env()
    lim = env.limits
    pmax, vmax = np.asarray(lim.pos_max), np.asarray(lim.vel_max)

    def factor(pos_frac, vel_frac):
        sp = rest_state(jnp.asarray(pos_frac * pmax, jnp.float32))
        sp = sp._replace(vel=jnp.asarray(vel_frac * vmax, jnp.float32))
        return float(soft_penalty_factor(lim, sp, 0.5))

    assert factor(0.5, 0.0) == pytest.approx(1.0)
    assert factor(0.0, -0.5) == pytest.approx(1.0)
    assert factor(0.75, 0.0) == pytest.approx(0.5, abs=1e-6)
    assert factor(0.0, -0.9) == pytest.approx(0.2, abs=1e-6)
    assert factor(1.2, 0.0) == 0.0


def test_brax_training_wrappers_auto_reset():
    # The wrappers' mechanics do not depend on the mode; the penalty range compiles fastest.
    env = _env(freq=FREQ, episode_seconds=0.25, action_mode="penalty_hard")  # 5 steps
    wrapped = brax_training.wrap(env, episode_length=env.episode_length)
    n = 4
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), n))
    step = jax.jit(wrapped.step)
    for k in range(env.episode_length):
        state = step(state, jnp.ones((n, 7), jnp.float32))
        assert float(state.done.max()) == (1.0 if k == env.episode_length - 1 else 0.0)
    # Auto-reset restored the setpoint state and the step count.
    np.testing.assert_array_equal(state.pipeline_state.step, 0)
    np.testing.assert_array_equal(state.pipeline_state.setpoint.vel, 0.0)
    state = step(state, jnp.ones((n, 7), jnp.float32))
    np.testing.assert_array_equal(state.pipeline_state.step, 1)


@pytest.mark.slow
@pytest.mark.parametrize("freq", [20.0, 240.0])
@pytest.mark.parametrize("policy_kind", ["random", "bang"])
def test_safe_mode_1000_episodes(freq, policy_kind):
    env, run = _runner("safe", freq, 1000)
    ep = run(jax.random.PRNGKey(2026), policy_kind == "bang")
    m = {k: np.asarray(v) for k, v in ep.metrics.items()}
    worst = _exact_violations(env, ep)
    print(f"\n{freq} Hz {policy_kind}: violation rate {m['violation'].max(axis=0).mean():.4f}, "
          f"exact worst {({k: float(v.max()) for k, v in worst.items()})}, "
          f"max_pos {m['max_pos'].max():.6f}, max_vel {m['max_vel'].max():.6f}, "
          f"mean velocity {m['velocity'].mean():.4f}")
    assert m["violation"].max() == 0.0 and m["unsafe_state"].max() == 0.0
    for name, value in worst.items():
        assert value.max() <= VIOLATION_TOL, f"{name} violated by {value.max():.3e}"
