"""Systems from Python against the CLI's recorded traces, the CLI's own specs, closed forms
of the rewards and termination rules, and gymnasium itself (through the bridge)."""
import json
import math

import gymnasium as gym
import numpy as np
import polars as pl
import pytest

import microbrl
from conftest import mbrl


def test_the_specs_are_the_clis():
    lines = mbrl("systems", "--json").stdout.strip().splitlines()
    cli = {s["name"]: s for s in map(json.loads, lines)}
    assert sorted(cli) == sorted(microbrl.systems())
    for name in microbrl.systems():
        assert microbrl.System(name).spec == cli[name]


def test_reset_and_step_replay_a_recorded_trace_bit_for_bit(traces):
    for name, base in traces.items():
        system = microbrl.System(name)
        frame = pl.read_parquet(f"{base}.parquet")
        action_names = system.spec["action"]["names"] if system.spec["action"]["type"] == "box" else [system.spec["action"]["name"]]
        for (episode,), rows in frame.group_by(["episode"], maintain_order=True):
            rows = rows.sort("step")
            obs = rows.select(system.observation_names).to_numpy()
            acts = rows.select(action_names).to_numpy()
            first = system.reset(int(rows["reset_seed"][0]))
            assert np.array_equal(first, obs[0]), name
            for t in range(len(rows) - 1):
                o, r, terminated, truncated = system.step(acts[t])
                assert np.array_equal(o, obs[t + 1]), (name, episode, t)
                assert r == rows["reward"][t], (name, episode, t)
                assert terminated == rows["terminated"][t], (name, episode, t)


def test_batched_reward_and_termination_are_the_closed_forms():
    rng = np.random.default_rng(0)
    pendulum = microbrl.System("pendulum")
    theta = rng.uniform(-np.pi, np.pi, 64)
    obs = np.column_stack([np.cos(theta), np.sin(theta), rng.uniform(-8, 8, 64)])
    act = rng.uniform(-2, 2, (64, 1))
    want = -(np.arctan2(obs[:, 1], obs[:, 0]) ** 2 + 0.1 * obs[:, 2] ** 2 + 0.001 * act[:, 0] ** 2)
    assert np.allclose(pendulum.reward(obs, act, obs), want, rtol=0, atol=1e-12)

    cartpole = microbrl.System("cartpole")
    states = rng.uniform([-3, -1, -0.3, -1], [3, 1, 0.3, 1], (200, 4))
    want = (np.abs(states[:, 0]) > 2.4) | (np.abs(states[:, 2]) > 12 * 2 * math.pi / 360)
    got = cartpole.terminated(states)
    assert got.dtype == np.bool_ and np.array_equal(got, want) and want.any() and not want.all()


def test_a_gymnasium_environment_through_the_bridge_is_gymnasiums():
    bridged = microbrl.System("gym:Pendulum-v1")
    assert bridged.action_space.shape == (1,)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=11)
    first = bridged.reset(11)
    assert np.allclose(first, obs.astype(np.float64), atol=1e-6)
    for u in [0.5, -1.5, 2.0]:
        want, reward, terminated, truncated, _ = env.step(np.array([u], dtype=np.float32))
        got, r, t, tr = bridged.step([u])
        assert np.allclose(got, want.astype(np.float64), atol=1e-5)
        assert r == pytest.approx(float(reward), abs=1e-5)


def test_bad_system_names_and_actions_raise_the_clis_errors():
    line = mbrl("record", "--system", "nosuch", "--policy", "random", "--episodes", "1", "--steps", "1", "--out", "/tmp/never", ok=False).stderr.strip()
    with pytest.raises(ValueError) as e:
        microbrl.System("nosuch")
    assert line.endswith(f": {e.value}"), (line, str(e.value))
    acrobot = microbrl.System("acrobot")
    acrobot.reset(0)
    with pytest.raises(ValueError, match="not an action index"):
        acrobot.step(7)
    pendulum = microbrl.System("pendulum")
    with pytest.raises(ValueError, match="reset"):
        pendulum.step([0.0])
    pendulum.reset(0)
    with pytest.raises(ValueError, match="outside"):
        pendulum.step([3.0])
    with pytest.raises(ValueError, match="columns"):
        pendulum.reward(np.zeros((2, 2)), np.zeros((2, 1)), np.zeros((2, 3)))
