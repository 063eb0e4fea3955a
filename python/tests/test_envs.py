"""Model environments: gymnasium's own checker on every built-in system and on a user's
logged system, the steps against the model and the system's closed-form reward, TimeLimit
truncation, and the vector environment's next-step autoreset."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import microbrl


@pytest.fixture(scope="session")
def arlin_models(traces):
    return {name: microbrl.fit("arlin", f"{base}.parquet") for name, base in traces.items()}


@pytest.fixture(scope="session")
def pendulum_mdn(traces):
    return microbrl.fit("darmdn:3", f"{traces['pendulum']}.parquet", set={"epochs": 3}, seed=5)


def test_gymnasiums_checker_passes_for_every_built_in_system(arlin_models, pendulum_mdn):
    for name, model in arlin_models.items():
        check_env(microbrl.ModelEnv(model), skip_render_check=True)
    check_env(microbrl.ModelEnv(pendulum_mdn), skip_render_check=True)
    assert isinstance(microbrl.ModelEnv(arlin_models["acrobot"]).action_space, gym.spaces.Discrete)


def test_a_logged_system_without_a_simulator_starts_from_its_traces_episodes(logged_trace):
    model = microbrl.fit("darmdn:3", f"{logged_trace}.parquet", set={"epochs": 2}, fit_attempts=1, keep_unhealthy=True)
    assert model.system.name == "log:pendulum_log" and not model.system.has_simulator
    with pytest.raises(ValueError, match="no simulator"):
        microbrl.ModelEnv(model)
    with pytest.raises(ValueError, match="no reward rule"):
        microbrl.ModelEnv(model, initial=logged_trace)

    def spec_reward(o, a, n):
        # The log spec's [reward] expression, in numpy.
        return -(o[0] ** 2 + 0.1 * o[1] ** 2 + 0.001 * float(np.asarray(a).reshape(-1)[0]) ** 2)

    starts = microbrl.open_trace(logged_trace)
    logged = starts.filter(starts["reward"].is_not_null()).select(["theta", "theta_dot", "torque", "reward"]).to_numpy()
    assert np.allclose([spec_reward(r[:2], r[2:3], None) for r in logged], logged[:, 3], rtol=0, atol=1e-12)
    env = microbrl.ModelEnv(model, initial=logged_trace, reward=spec_reward, max_episode_steps=25)
    check_env(env, skip_render_check=True)
    firsts = starts.filter(starts["step"] == 0).select(model.system.observation_names).to_numpy()
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        assert any(np.array_equal(obs, f) for f in firsts)
        for _ in range(40):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            # The logged angle stays in [−π, π) whatever the model predicts.
            assert -np.pi <= obs[0] < np.pi
            if truncated:
                break
        assert truncated


def test_steps_are_the_models_draws_and_the_systems_reward(pendulum_mdn):
    env = microbrl.ModelEnv(pendulum_mdn)
    assert env.max_episode_steps == 200
    obs, _ = env.reset(seed=4)
    twin = microbrl.ModelEnv(pendulum_mdn)
    assert np.array_equal(twin.reset(seed=4)[0], obs)
    rng = np.random.default_rng(0)
    low, high = env.observation_space.low, env.observation_space.high
    for t in range(200):
        u = rng.uniform(-2, 2, 1)
        nxt, reward, terminated, truncated, _ = env.step(u)
        again, *_ = twin.step(u)
        assert np.array_equal(nxt, again), "the same seed steps the same way"
        theta = np.arctan2(obs[1], obs[0])
        assert reward == pytest.approx(-(theta**2 + 0.1 * obs[2] ** 2 + 0.001 * u[0] ** 2), abs=1e-12)
        assert np.all(nxt >= low) and np.all(nxt <= high)
        assert not terminated and truncated == (t == 199)
        obs = nxt
    own = microbrl.ModelEnv(pendulum_mdn, reward=lambda o, a, n: 1.0, terminated=lambda n: n[2] > 0, max_episode_steps=5)
    own.reset(seed=0)
    _, r, term, trunc, _ = own.step([0.0])
    assert r == 1.0 and isinstance(term, bool)


def test_a_deterministic_models_env_steps_its_mean_clipped_into_the_space(traces):
    model = microbrl.fit("darmdn_det:3", f"{traces['pendulum']}.parquet", set={"epochs": 3})
    env = microbrl.ModelEnv(model)
    obs, _ = env.reset(seed=1)
    for u in [-2.0, 0.3, 2.0, 1.0]:
        nxt, *_ = env.step([u])
        want = np.clip(model.predict_mean(obs, [u])[0], env.observation_space.low, env.observation_space.high)
        assert np.array_equal(nxt, want)
        obs = nxt


def test_the_vector_env_is_n_envs_in_one_call_with_next_step_autoreset(pendulum_mdn, arlin_models):
    vec = microbrl.ModelVectorEnv(pendulum_mdn, num_envs=1, max_episode_steps=6)
    one = microbrl.ModelEnv(pendulum_mdn, max_episode_steps=6)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    o_vec, _ = vec.reset(seed=7)
    o_one, _ = one.reset(seed=7)
    assert np.array_equal(o_vec[0], o_one)
    for t in range(6):
        u = np.array([[0.1 * t]])
        a, ra, ta, tra, _ = vec.step(u)
        b, rb, tb, trb, _ = one.step(u[0])
        assert np.array_equal(a[0], b) and ra[0] == rb and tra[0] == trb
    assert tra[0]
    # The step after the end resets: reward 0, neither flag, a fresh start.
    a, r, term, trunc, _ = vec.step(np.array([[0.0]]))
    assert r[0] == 0.0 and not term[0] and not trunc[0]

    n = 16
    vec = microbrl.ModelVectorEnv(arlin_models["cartpole"], num_envs=n)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (n, 4) and vec.observation_space.shape == (n, 4)
    ended_before = np.zeros(n, dtype=bool)
    for _ in range(80):
        obs, rew, term, trunc, _ = vec.step(vec.action_space.sample())
        assert np.all(rew[ended_before] == 0.0)
        ended_before = term | trunc
    assert obs.shape == (n, 4)


def test_bad_env_arguments_raise(arlin_models):
    model = arlin_models["pendulum"]
    with pytest.raises(ValueError):
        microbrl.ModelEnv("not a model")
    with pytest.raises(ValueError, match="columns"):
        microbrl.ModelEnv(model, initial=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="num_envs"):
        microbrl.ModelVectorEnv(model, num_envs=0)
    env = microbrl.ModelEnv(model)
    with pytest.raises(gym.error.ResetNeeded):
        env.step([0.0])
