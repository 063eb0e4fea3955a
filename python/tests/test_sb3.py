"""Stable-Baselines3 against microbrl's environments, as an SB3 user takes them: SB3's own
`check_env`, SAC inside a model on a box with non-symmetric bounds, an agent trained in a
model moved onto the real environment with `set_env`, and `microbrl.sb3.ModelVecEnv` (one
native call per step for N episodes) under PPO and VecMonitor, its steps checked against
the model's own `transition`."""
import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import VecMonitor

import microbrl
from microbrl.sb3 import ModelVecEnv
from test_envs import arlin_models, asymmetric_trace  # noqa: F401  (fixtures)


@pytest.fixture(scope="session")
def pendulum_model(traces):
    return microbrl.fit("darmdn:3", f"{traces['pendulum']}.parquet", set={"epochs": 3}, seed=5)


def sb3_warnings(env):
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        check_env(env)
    return sorted({str(w.message) for w in seen})


def test_sb3s_checker_warns_no_more_than_for_gymnasiums_own_environment(pendulum_model, arlin_models):
    # SB3 recommends a [−1, 1] action box for Pendulum-v1 itself; nothing beyond that.
    assert sb3_warnings(microbrl.ModelEnv(pendulum_model)) == sb3_warnings(gym.make("Pendulum-v1"))
    for name, real in (("cartpole", "CartPole-v1"), ("mountaincar_continuous", "MountainCarContinuous-v0")):
        env = microbrl.ModelEnv(arlin_models[name])
        assert env.observation_space == gym.make(real).observation_space, name
        assert sb3_warnings(env) == sb3_warnings(gym.make(real)), name


def test_an_agent_trained_in_a_model_moves_to_the_real_environment(pendulum_model):
    agent = SAC("MlpPolicy", microbrl.ModelEnv(pendulum_model), learning_starts=50, batch_size=32, seed=0)
    agent.learn(120)
    real = gym.make("Pendulum-v1")
    agent.set_env(real)  # SB3 refuses spaces that differ ("Observation spaces do not match")
    agent.learn(60, reset_num_timesteps=False)
    assert agent.num_timesteps == 180


def test_sac_learns_on_a_box_with_non_symmetric_bounds(asymmetric_trace):  # noqa: F811
    model = microbrl.fit("darmdn:1", f"{asymmetric_trace}.parquet", set={"epochs": 2}, fit_attempts=1, keep_unhealthy=True)
    env = microbrl.ModelEnv(model, initial=asymmetric_trace, reward=lambda o, a, n: -abs(n[1]), max_episode_steps=50)
    assert (env.action_space.low[0], env.action_space.high[0]) == (np.float64(-2.2), np.float64(2.1))
    # SAC's rescaled actions land a hair outside [−2.2, 2.1]; the environment takes them.
    agent = SAC("MlpPolicy", env, learning_starts=50, batch_size=32, seed=1)
    agent.learn(300)
    assert agent.num_timesteps == 300


def test_the_sb3_vec_env_steps_the_model_and_resets_in_the_same_step(pendulum_model):
    n, limit = 4, 5
    vec = ModelVecEnv(pendulum_model, n, max_episode_steps=limit)
    vec.seed(3)
    obs = vec.reset()
    assert obs.shape == (n, 3) and obs.dtype == np.float32 and vec.observation_space == gym.make("Pendulum-v1").observation_space
    # The same steps, computed here from the model's own batched call and a copy of the
    # environment's draw stream.
    state, rng = vec._obs.copy(), pickle.loads(pickle.dumps(vec._rng))
    for t in range(limit):
        actions = np.linspace(-2, 2, n).reshape(n, 1) * np.cos(t)
        obs, rewards, dones, infos = vec.step(actions)
        nxt, want_rewards, _ = pendulum_model.transition(state, actions, rng)
        assert np.array_equal(rewards, want_rewards.astype(np.float32))
        if t < limit - 1:
            assert not dones.any() and np.array_equal(obs, nxt.astype(np.float32))
            state = nxt
    # The time limit ends every episode in the same step: the final observation in the
    # infos, flagged as truncated, and the next episode's first observation returned.
    assert dones.all()
    for i in range(n):
        assert np.array_equal(infos[i]["terminal_observation"], nxt[i].astype(np.float32))
        assert infos[i]["TimeLimit.truncated"] is True
    assert not np.array_equal(obs, nxt.astype(np.float32))
    # The same seed, the same run.
    again = ModelVecEnv(pendulum_model, n, max_episode_steps=limit)
    again.seed(3)
    vec.seed(3)
    assert np.array_equal(again.reset(), vec.reset())


def test_ppo_trains_on_the_sb3_vec_env_and_vecmonitor_logs_its_episodes(pendulum_model):
    vec = VecMonitor(ModelVecEnv(pendulum_model, 8, max_episode_steps=20))
    agent = PPO("MlpPolicy", vec, n_steps=40, batch_size=64, n_epochs=1, seed=0)
    agent.learn(640)
    assert len(agent.ep_info_buffer) == 8 * 640 // (8 * 20)
    assert all(info["l"] == 20 for info in agent.ep_info_buffer)
    # Picklable as SB3 saves its environments' settings: a deep copy steps as the original.
    twin = copy.deepcopy(vec.venv)
    a = np.zeros((8, 1))
    assert np.array_equal(twin.step(a)[0], vec.venv.step(a)[0])
