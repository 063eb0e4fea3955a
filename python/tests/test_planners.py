"""Planners from Python give the CLI's actions for the same seeds: on the true dynamics and
on a learned model, replaying what `mbrl record --policy …` logged."""
import numpy as np
import polars as pl

import microbrl
from conftest import mbrl


def replay(planner, system, trace, steps):
    frame = pl.read_parquet(f"{trace}.parquet")
    action_names = system.spec["action"]["names"] if system.spec["action"]["type"] == "box" else [system.spec["action"]["name"]]
    run_seed = 4
    for (episode,), rows in frame.group_by(["episode"], maintain_order=True):
        rows = rows.sort("step")
        logged = rows.select(action_names).to_numpy()[:-1]
        reset_seed, policy_seed = microbrl.episode_seeds(run_seed, episode)
        assert reset_seed == rows["reset_seed"][0]
        obs = system.reset(reset_seed)
        planner.reset(policy_seed)
        for t in range(steps):
            action = planner.plan(obs)
            assert np.array_equal(np.atleast_1d(np.asarray(action, dtype=np.float64)), logged[t]), (episode, t)
            obs, *_ = system.step(action)


def test_true_dynamics_planners_give_the_clis_actions(work):
    for system_name, planner_name in [("pendulum", "true-cem:40,horizon=8"), ("acrobot", "true-rs:30,horizon=6")]:
        out = work / f"planned_{system_name}"
        mbrl("record", "--system", system_name, "--policy", planner_name, "--episodes", "2", "--steps", "12", "--seed", "4", "--out", out)
        system = microbrl.System(system_name)
        replay(microbrl.Planner(planner_name, "true", system), system, out, 12)


def test_a_learned_model_planner_gives_the_clis_actions(work, traces):
    model_path = work / "planning_model"
    mbrl("train", "--model", "darmdn:3", "--trace", f"{traces['pendulum']}.parquet", "--set", "epochs=2", "--out", model_path)
    out = work / "planned_on_model"
    mbrl("record", "--system", "pendulum", "--policy", "icem:30,horizon=6", "--model", model_path, "--episodes", "2", "--steps", "10", "--seed", "4", "--out", out)
    model = microbrl.load_model(model_path)
    replay(microbrl.Planner("icem:30,horizon=6", model), microbrl.System("pendulum"), out, 10)
    model.close()  # the planner keeps its own reference
    planner = microbrl.Planner("icem:30,horizon=6", microbrl.load_model(model_path))
    planner.reset(1)
    assert planner.plan(np.array([1.0, 0.0, 0.0])).shape == (1,)


def test_plan_sequence_returns_the_whole_best_sequence_and_its_predicted_path():
    # On the true dynamics: the predicted path is the simulator's own rollout of the sequence.
    system = microbrl.System("pendulum")
    obs = system.reset(3)
    planner = microbrl.Planner("true-cem:40,horizon=8", "true", system)
    twin = microbrl.Planner("true-cem:40,horizon=8", "true", system)
    planner.reset(5)
    twin.reset(5)
    actions, path = planner.plan_sequence(obs)
    assert actions.shape == (8, 1) and path.shape == (8, 3)
    # Its first action is plan()'s, from the same seeds.
    assert np.array_equal(actions[0], twin.plan(obs))
    replay = microbrl.System("pendulum")
    replay.reset(3)
    for h in range(8):
        stepped, *_ = replay.step(actions[h])
        assert np.allclose(path[h], stepped, rtol=0, atol=1e-12), h
    assert np.all(np.abs(actions) <= 2.0)
    # A discrete space gives indices.
    acrobot = microbrl.System("acrobot")
    seq, _ = microbrl.Planner("true-rs:20,horizon=5", "true", acrobot).plan_sequence(acrobot.reset(0))
    assert seq.shape == (5,) and seq.dtype.kind == "i" and set(seq) <= {0, 1, 2}
