"""Model environments: gymnasium's own checker on every built-in system and on a user's
logged system, the steps against the model and the system's closed-form reward, TimeLimit
truncation, and the vector environment's next-step autoreset."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import microbrl
from conftest import REPO, TOOLS, mbrl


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
        # The reward of the float64 step; the agent sees its float32 observations, as
        # gymnasium's Pendulum-v1 shows its own.
        assert nxt.dtype == np.float32
        theta = np.arctan2(obs[1], obs[0])
        assert reward == pytest.approx(-(theta**2 + 0.1 * obs[2] ** 2 + 0.001 * u[0] ** 2), abs=2e-5)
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
    # The environment's own state is float64 (its observations float32): follow it from a
    # float64 start.
    state = np.array([np.cos(0.4), np.sin(0.4), -1.3])
    obs, _ = env.reset(seed=1, options={"initial_observation": state})
    assert np.array_equal(obs, state.astype(np.float32))
    low, high = env.observation_space.low.astype(np.float64), env.observation_space.high.astype(np.float64)
    for u in [-2.0, 0.3, 2.0, 1.0]:
        nxt, *_ = env.step([u])
        state = np.clip(model.predict_mean(state, [u])[0], low, high)
        assert np.array_equal(nxt, state.astype(np.float32))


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


def test_an_environment_whose_rules_mbrl_does_not_know_asks_for_them(work):
    # HalfCheetah's reward is a function of the MuJoCo state's x velocity, which its
    # observation leaves out: mbrl has no rule for it (the CLI refuses to plan on it).
    base = work / "random_cheetah"
    mbrl("record", "--system", "gym:HalfCheetah-v5", "--policy", "random", "--episodes", "1", "--steps", "40", "--seed", "0", "--out", base)
    model = microbrl.fit("darmdn:1", f"{base}.parquet", set={"epochs": 2}, fit_attempts=1, keep_unhealthy=True)
    assert not model.system.has_reward_rule and not model.system.has_termination_rule
    starts = f"{base}.parquet"
    for make in (lambda **kw: microbrl.ModelEnv(model, initial=starts, **kw), lambda **kw: microbrl.ModelVectorEnv(model, 2, initial=starts, **kw)):
        with pytest.raises(ValueError, match="no reward or termination rule.*give reward= and terminated="):
            make()
        with pytest.raises(ValueError, match="no termination rule.*give terminated="):
            make(reward=lambda o, a, n: 0.0)
        with pytest.raises(ValueError, match="no reward rule.*give reward="):
            make(terminated=lambda n: False)
    env = microbrl.ModelEnv(model, initial=starts, reward=lambda o, a, n: float(n[8]), terminated=lambda n: False, max_episode_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        # The user's reward: the next observation's forward velocity, finite.
        assert reward == obs[8] and np.isfinite(reward) and not terminated
    assert truncated
    # The systems whose rules mbrl knows keep them.
    assert microbrl.System("gym:Pendulum-v1").has_reward_rule and microbrl.System("pendulum").has_termination_rule


@pytest.fixture(scope="session")
def asymmetric_trace(work):
    """A user's logged pendulum whose motor takes [−2.2, 2.1] N·m: bounds on which SB3's
    rescaling and float32 rounding land a hair outside."""
    import subprocess
    import sys

    log = work / "asym.mcap"
    subprocess.run([sys.executable, str(TOOLS / "write_pendulum_log.py"), "ros2", str(log), str(work / "asym.truth.json")], check=True)
    text = (REPO / "tests" / "data" / "pendulum_log.toml").read_text()
    spec = work / "asym.toml"
    text = text.replace("low = -2.0\nhigh = 2.0", "low = -2.2\nhigh = 2.1").replace('name = "pendulum_log"', 'name = "pendulum_log_asym"')
    spec.write_text(text)
    assert "high = 2.1" in text and "pendulum_log_asym" in text
    out = work / "asym_trace"
    mbrl("import-mcap", log, "--spec", spec, "--out", out)
    return out


def test_actions_a_few_ulps_outside_the_box_are_taken_at_the_bound(asymmetric_trace):
    model = microbrl.fit("darmdn:1", f"{asymmetric_trace}.parquet", set={"epochs": 2}, fit_attempts=1, keep_unhealthy=True)
    space = model.system.action_space
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    assert (low[0], high[0]) == (-2.2, 2.1)
    # Stable-Baselines3's unscale of a squashed +1 (SAC, TD3, DDPG), and a float32 action
    # space's −2.2, both a hair outside the box.
    sb3_high = low + 0.5 * (np.ones(1) + 1.0) * (high - low)
    f32_low = np.float32(low).astype(np.float64)
    assert sb3_high[0] > high[0] and f32_low[0] < low[0]
    env = microbrl.ModelEnv(model, initial=asymmetric_trace, reward=lambda o, a, n: 0.0, max_episode_steps=50)
    obs, _ = env.reset(seed=0)
    env.step(sb3_high)
    env.step(np.float32(low))
    # Taken as the bound itself: the same draw as the bound, from the same stream.
    start = np.array([[0.1, -0.2]])
    for outside, bound in ((sb3_high, high), (f32_low, low)):
        moved = model.transition(start, outside.reshape(1, 1), microbrl.Rng(3))
        exact = model.transition(start, bound.reshape(1, 1), microbrl.Rng(3))
        assert np.array_equal(moved[0], exact[0])
        assert np.array_equal(model.predict_mean(start, outside.reshape(1, 1)), model.predict_mean(start, bound.reshape(1, 1)))
    # Beyond a few ulps it is still a bad action, named.
    with pytest.raises(ValueError, match="outside"):
        env.step(high + 1e-4)
    vector = microbrl.ModelVectorEnv(model, 2, initial=asymmetric_trace, reward=lambda o, a, n: np.zeros(len(o)), max_episode_steps=50)
    vector.reset(seed=0)
    vector.step(np.array([sb3_high, f32_low]))


def test_models_and_environments_work_from_other_threads(pendulum_mdn):
    from concurrent.futures import ThreadPoolExecutor

    def episode(env, seed):
        obs, _ = env.reset(seed=seed)
        rewards = []
        for t in range(20):
            obs, reward, *_ = env.step(np.array([np.sin(t)]))
            rewards.append(reward)
        return obs, rewards

    alone = [episode(microbrl.ModelEnv(pendulum_mdn), s) for s in (0, 1)]
    # Two environments of one model, each in its own thread, made there too.
    with ThreadPoolExecutor(2) as pool:
        threaded = list(pool.map(lambda s: episode(microbrl.ModelEnv(pendulum_mdn), s), (0, 1)))
    for (o1, r1), (o2, r2) in zip(alone, threaded):
        assert np.array_equal(o1, o2) and r1 == r2
    # Two threads on one model at once, and a model made in one thread, used and dropped in another.
    rows = np.tile([[0.3, -0.1, 0.5]], (64, 1))
    actions = np.linspace(-2, 2, 64).reshape(-1, 1)
    want = pendulum_mdn.predict_mean(rows, actions)
    with ThreadPoolExecutor(2) as pool:
        for got in pool.map(lambda _: pendulum_mdn.predict_mean(rows, actions), range(8)):
            assert np.array_equal(got, want)
    system = microbrl.System("pendulum")
    with ThreadPoolExecutor(1) as pool:
        first = pool.submit(system.reset, 4).result()
        stepped = pool.submit(system.step, np.array([1.0])).result()
    assert np.array_equal(first, microbrl.System("pendulum").reset(4))
    assert np.isfinite(stepped[1])
    del system


def test_models_and_environments_pickle_and_deep_copy_as_themselves(pendulum_mdn):
    import copy
    import pickle

    rows = np.array([[0.3, -0.1, 0.5], [0.9, 0.4, -2.0]])
    actions = np.array([[1.5], [-0.5]])
    again = pickle.loads(pickle.dumps(pendulum_mdn))
    assert again is not pendulum_mdn and again.name == pendulum_mdn.name
    assert np.array_equal(again.predict_mean(rows, actions), pendulum_mdn.predict_mean(rows, actions))
    assert np.array_equal(again.sample(rows, actions, seed=4), pendulum_mdn.sample(rows, actions, seed=4))
    # An environment mid-episode: its copy goes on with the same draws.
    env = microbrl.ModelEnv(pendulum_mdn, max_episode_steps=30)
    env.reset(seed=3)
    env.step(np.array([0.5]))
    twin = copy.deepcopy(env)
    shipped = pickle.loads(pickle.dumps(env))
    for t in range(10):
        a = np.array([np.cos(t)])
        want = env.step(a)
        for other in (twin, shipped):
            got = other.step(a)
            assert np.array_equal(got[0], want[0]) and got[1:4] == want[1:4]
    # gym.make deep-copies its kwargs; the registered id gets gymnasium's TimeLimit.
    gym.register("MicrobrlTestPendulum-v0", entry_point="microbrl:ModelEnv", kwargs={"model": pendulum_mdn}, max_episode_steps=7)
    made = gym.make("MicrobrlTestPendulum-v0")
    made.reset(seed=0)
    for step in range(1, 8):
        *_, truncated, _ = made.step(made.action_space.sample())
        assert truncated == (step == 7)
    vector = gym.make_vec("MicrobrlTestPendulum-v0", num_envs=2, vectorization_mode="sync")
    obs, _ = vector.reset(seed=[1, 2])
    assert obs.shape == (2, 3)


def test_resets_take_an_initial_observation_and_a_seed_per_env(pendulum_mdn):
    env = microbrl.ModelEnv(pendulum_mdn)
    start = np.array([np.cos(0.2), np.sin(0.2), 0.7])
    obs, _ = env.reset(seed=0, options={"initial_observation": start})
    assert np.array_equal(obs, start.astype(np.float32))
    with pytest.raises(ValueError, match="initial_observation"):
        env.reset(options={"initial_observation": [np.nan, 0.0, 0.0]})
    vector = microbrl.ModelVectorEnv(pendulum_mdn, 3)
    starts = np.array([start, -start, 2 * start]) * [1, 1, 0.5]
    obs, _ = vector.reset(seed=5, options={"initial_observations": starts})
    assert np.array_equal(obs, starts.astype(np.float32))
    # One seed per env, as SyncVectorEnv takes them: the same list gives the same starts.
    first, _ = vector.reset(seed=[1, 2, 3])
    second, _ = vector.reset(seed=[1, 2, 3])
    other, _ = vector.reset(seed=[1, 2, 4])
    assert np.array_equal(first, second) and not np.array_equal(first, other)
    with pytest.raises(ValueError, match="3 envs"):
        vector.reset(seed=[1, 2])


def test_gym_make_leaves_truncation_to_its_time_limit(pendulum_mdn):
    # Pendulum's own limit is 200 steps; the id registers 250, and only gymnasium's
    # TimeLimit counts them (a ModelEnv left at its own limit would end at 200).
    microbrl.register("MicrobrlLongPendulum-v0", pendulum_mdn, max_episode_steps=250)
    assert gym.spec("MicrobrlLongPendulum-v0").max_episode_steps == 250
    env = gym.make("MicrobrlLongPendulum-v0")
    env.reset(seed=0)
    for step in range(1, 251):
        *_, truncated, _ = env.step(np.array([0.0]))
        assert truncated == (step == 250), step
    endless = microbrl.ModelEnv(pendulum_mdn, time_limit=False)
    endless.reset(seed=0)
    assert not any(endless.step(np.array([0.0]))[3] for _ in range(300))
    with pytest.raises(ValueError, match="not both"):
        microbrl.ModelEnv(pendulum_mdn, max_episode_steps=5, time_limit=False)
    # Without a limit given, the system's: one TimeLimit of 200.
    microbrl.register("MicrobrlPendulum-v0", pendulum_mdn)
    made = gym.make("MicrobrlPendulum-v0")
    made.reset(seed=1)
    ends = [made.step(np.array([0.5]))[3] for _ in range(200)]
    assert ends == [False] * 199 + [True] and gym.spec("MicrobrlPendulum-v0").max_episode_steps == 200


def test_the_step_that_autoresets_an_episode_ignores_its_action(pendulum_mdn):
    vec = microbrl.ModelVectorEnv(pendulum_mdn, 3, max_episode_steps=2)
    vec.reset(seed=0)
    for _ in range(2):
        *_, truncated, _ = vec.step(np.zeros((3, 1)))
    assert truncated.all()
    # gymnasium's next-step autoreset ignores these actions; even ones that are no action
    # (NaN, far outside the box) must not fail the step of the whole batch.
    obs, rewards, terminated, truncated, _ = vec.step(np.array([[np.nan], [99.0], [0.0]]))
    assert (rewards == 0).all() and not terminated.any() and not truncated.any()
    assert np.isfinite(obs).all()
    # A live row's bad action is still refused.
    with pytest.raises(ValueError, match="outside"):
        vec.step(np.array([[0.0], [99.0], [0.0]]))


def test_an_environment_that_never_ends_an_episode_says_so(arlin_models):
    import warnings

    # Raw Acrobot has no episode limit and no termination: SB3's Monitor would log nothing.
    with pytest.warns(UserWarning, match="never ends an episode.*max_episode_steps="):
        microbrl.ModelEnv(arlin_models["acrobot"])
    with pytest.warns(UserWarning, match="never ends an episode"):
        microbrl.ModelVectorEnv(arlin_models["acrobot"], 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        microbrl.ModelEnv(arlin_models["acrobot"], max_episode_steps=200)
        microbrl.ModelEnv(arlin_models["acrobot"], time_limit=False)  # asked for
        microbrl.ModelEnv(arlin_models["pendulum"])  # its 200-step limit
        microbrl.ModelEnv(arlin_models["cartpole"])  # it terminates
