"""A trained model as a gymnasium environment: `ModelEnv` (one episode) and `ModelVectorEnv`
(N episodes stepped in one native batched call), for model-free agents trained inside a
learned model (Dyna) and for debugging a model by acting in it.

What a step is: the model's next observation of (observation, action) — a draw, or the mean
of a deterministic model — then the system's own reward and termination rule on it (or the
callables given), and TimeLimit truncation after `max_episode_steps` (the system's episode
limit by default). Predicted angles are wrapped into [−π, π) and bounded observables clipped
into their bounds, so every observation lies in `observation_space` (the authors' model
environment clips the same way; a draw past a bound would otherwise compound).

Spaces: those of the real gymnasium environment where there is one — a `gym:ENV_ID`
system's own, and for the built-in `pendulum`, `cartpole` and `mountaincar_continuous`
gymnasium's Pendulum-v1, CartPole-v1 and MountainCarContinuous-v0 (float32, their bounds) —
so that an agent trained inside a model moves to the real environment (Stable-Baselines3's
`set_env` compares the spaces). Observations are returned in the space's dtype; the
environment's own state, and what the `reward` and `terminated` callables see, stay float64,
as gymnasium's environments keep theirs. Other systems (raw-angle Acrobot, logged systems)
keep mbrl's float64 spaces.

Initial observations: `initial=None` draws from the system's own reset distribution
(built-in simulators); a trace path takes its episodes' first observations; an array (M × d)
gives them directly. Each reset picks one uniformly with the env's `np_random`, unless
`reset(options={"initial_observation": obs})` (vector: `"initial_observations"`, N × d)
gives it: an MBPO-style branch from a real state.
"""
from __future__ import annotations

import os

import warnings

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ._load import _native
from .frames import open_trace
from .models import Model
from .systems import System, action_rows, rows

# Built-in systems that observe what a gymnasium environment observes, in its order.
GYMNASIUM_TWINS = {
    "pendulum": "Pendulum-v1",
    "cartpole": "CartPole-v1",
    "mountaincar_continuous": "MountainCarContinuous-v0",
}

_SPACES: dict = {}


def env_spaces(system: System):
    """(observation space, action space) of the model environments of `system`: the real
    gymnasium environment's where it has one (see the module's doc), else mbrl's."""
    name = system.name
    if name not in _SPACES:
        twin = name[len("gym:"):] if name.startswith("gym:") else GYMNASIUM_TWINS.get(name)
        spaces = (system.observation_space, system.action_space)
        if twin is not None:
            real = gym.make(twin, disable_env_checker=True)
            theirs = (real.observation_space, real.action_space)
            real.close()
            same_shape = theirs[0].shape == spaces[0].shape and (
                theirs[1].n == spaces[1].n if isinstance(spaces[1], gym.spaces.Discrete) else theirs[1].shape == spaces[1].shape
            )
            if not same_shape:
                raise ValueError(f"{name}: gymnasium's {twin} has other spaces ({theirs}) than mbrl's ({spaces})")
            spaces = theirs
        _SPACES[name] = spaces
    return _SPACES[name]


def _starts(model: Model, initial):
    """The initial-observation source: None (the system's reset), or an M × d array."""
    d = model.system.observation_dim
    if initial is None:
        if not model.system.has_simulator:
            raise ValueError(
                f"{model.system.name} has no simulator of ours: give initial= (a trace path or an M × d array of observations)"
            )
        return None
    if isinstance(initial, (str, os.PathLike)):
        frame = open_trace(initial)
        names = model.system.observation_names
        firsts = frame.filter(frame["step"] == 0).select(names).to_numpy()
        if firsts.shape[0] == 0:
            raise ValueError(f"{initial}: no episode starts in the trace")
        return np.ascontiguousarray(firsts, dtype=np.float64)
    starts = rows(initial, d, "initial")
    if starts.shape[0] == 0 or not np.isfinite(starts).all():
        raise ValueError("initial must hold at least one row of finite observations")
    return starts


def _initial(model: Model, starts, np_random: np.random.Generator, n: int) -> np.ndarray:
    if starts is None:
        seeds = np_random.integers(0, 2**63 - 1, size=n, dtype=np.int64)
        return model.system.initial_observations(seeds.astype(np.uint64))
    picked = np_random.integers(0, starts.shape[0], size=n)
    return starts[picked].copy()


def _given_starts(model: Model, options, key: str, n: int):
    """The initial observations `options[key]` gives (n × d, finite), or None."""
    if not options or key not in options:
        return None
    starts = rows(options[key], model.system.observation_dim, key)
    if starts.shape[0] != n or not np.isfinite(starts).all():
        raise ValueError(f"options['{key}'] must hold {n} row(s) of finite observations, got shape {starts.shape}")
    return starts.copy()


def _seeded(seed, n: int):
    """gymnasium's `reset(seed=…)` of a vector env: an int, or one seed per env (a list, as
    SyncVectorEnv takes; all None reseeds nothing). Returns (Generator, its seed as
    gymnasium records it: the int, or -1 for a list), or None."""
    if seed is None:
        return None
    if isinstance(seed, (list, tuple, np.ndarray)):
        seeds = list(seed)
        if len(seeds) != n:
            raise ValueError(f"reset(seed=…) got {len(seeds)} seeds for {n} envs")
        if all(s is None for s in seeds):
            return None
        if any(s is None for s in seeds):
            raise ValueError("reset(seed=[…]): give a seed for every env or for none")
        return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(s) for s in seeds]))), -1
    return gym.utils.seeding.np_random(int(seed))


def batched_step(env, space, actions, skip=None):
    """One step of `env.num_envs` model episodes in one native call, before any autoreset:
    (next observations N × d float64, rewards, terminated, truncated), the `reward` and
    `terminated` callables applied to the batch when given, the step counts advanced.
    Rows in the `skip` mask (episodes the step resets) are not stepped: their action is
    ignored, whatever it is, and their row stays as it was with reward 0. Shared by
    `ModelVectorEnv` and `microbrl.sb3.ModelVecEnv`, which reset differently."""
    n = env.num_envs
    live = None if skip is None or not np.count_nonzero(skip) else np.flatnonzero(~skip)
    if live is None:
        a = action_rows(space, actions, n)
        nxt, rewards, terminated = env.model._native.transition(env._obs, a, env._rng)
    else:
        nxt, rewards, terminated = env._obs.copy(), np.zeros(n), np.zeros(n, dtype=bool)
        if live.size:
            acts = np.asarray(actions)[live]
            a = action_rows(space, acts, live.size)
            nxt[live], rewards[live], terminated[live] = env.model._native.transition(env._obs[live], a, env._rng)
    if env._reward is not None:
        rewards = np.asarray(env._reward(env._obs.copy(), actions, nxt.copy()), dtype=np.float64).reshape(n)
    if env._terminated is not None:
        terminated = np.asarray(env._terminated(nxt.copy()), dtype=bool).reshape(n)
    env._steps += 1
    limit = env.max_episode_steps
    truncated = env._steps >= limit if limit is not None else np.zeros(n, dtype=bool)
    return nxt, rewards, terminated, truncated


def _check_rules(model: Model, reward, terminated):
    """Refuses a model environment whose rewards would be NaN or whose episodes would never
    end for want of the system's own rules: the user gives them."""
    system = model.system
    missing = [
        name
        for name, given, known in (
            ("reward=", reward, system.has_reward_rule),
            ("terminated=", terminated, system.has_termination_rule),
        )
        if given is None and not known
    ]
    if not missing:
        return
    rules = " or ".join(name.rstrip("=").replace("terminated", "termination") for name in missing)
    if system.name.startswith("log:"):
        why = "a logged system's rewards were computed at import"
    else:
        why = "mbrl knows no such rule of this gymnasium environment's observations"
    raise ValueError(f"{system.name} has no {rules} rule of its own ({why}): give {' and '.join(missing)}")


def _warn_if_endless(model: Model, limit, terminated, time_limit: bool):
    """An env with no time limit on a system that never terminates never ends an episode:
    SB3's Monitor then logs none. Said once, where it is made (not with `time_limit=False`,
    which asks for it)."""
    never_ends = not model.system.spec.get("terminates", False) and terminated is None
    if time_limit and limit is None and never_ends:
        warnings.warn(
            f"{model.system.name} has no episode limit and never terminates: this model environment never ends an episode "
            "(an agent's episode statistics stay empty); give max_episode_steps=",
            stacklevel=3,
        )


def _spec_limit(model: Model, max_episode_steps, time_limit: bool = True):
    """The env's own time limit: `max_episode_steps`, else the system's episode limit; None
    (never truncates) with `time_limit=False`, for a wrapper's TimeLimit to do it."""
    if not time_limit:
        if max_episode_steps is not None:
            raise ValueError("give max_episode_steps or time_limit=False, not both")
        return None
    if max_episode_steps is None:
        return model.system.spec.get("episode_limit")
    if int(max_episode_steps) < 1:
        raise ValueError("max_episode_steps must be at least 1")
    return int(max_episode_steps)


class ModelEnv(gym.Env):
    """`ModelEnv(model, initial=None, reward=None, terminated=None, max_episode_steps=None,
    time_limit=True)`.

    `reward(obs, action, next_obs) -> float` and `terminated(next_obs) -> bool` replace the
    system's own rules when given. The env truncates after `max_episode_steps` (default: the
    system's episode limit); with `time_limit=False` it never does, for gymnasium's
    TimeLimit to (`microbrl.register` registers it so, and `gym.make` then wraps one TimeLimit,
    not two).
    """

    metadata = {"render_modes": []}

    def __init__(self, model: Model, initial=None, reward=None, terminated=None, max_episode_steps=None, time_limit=True):
        if not isinstance(model, Model):
            raise ValueError("model must be a microbrl.Model (fit or load_model)")
        self.model = model
        self.observation_space, self.action_space = env_spaces(model.system)
        self._dtype = self.observation_space.dtype
        self._starts = _starts(model, initial)
        _check_rules(model, reward, terminated)
        self._reward = reward
        self._terminated = terminated
        self.max_episode_steps = _spec_limit(model, max_episode_steps, time_limit)
        _warn_if_endless(model, self.max_episode_steps, terminated, time_limit)
        self._obs = None
        self._steps = 0
        self._rng = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        given = _given_starts(self.model, options, "initial_observation", 1)
        self._obs = given if given is not None else _initial(self.model, self._starts, self.np_random, 1)
        self._rng = _native.Rng(int(self.np_random.integers(0, 2**63 - 1)))
        self._steps = 0
        return self._obs[0].astype(self._dtype), {}

    def step(self, action):
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = action_rows(self.action_space, action, 1)
        nxt, rew, term = self.model._native.transition(self._obs, a, self._rng)
        obs = nxt[0]
        reward = float(rew[0]) if self._reward is None else float(self._reward(self._obs[0].copy(), action, obs.copy()))
        terminated = bool(term[0]) if self._terminated is None else bool(self._terminated(obs.copy()))
        self._steps += 1
        truncated = self.max_episode_steps is not None and self._steps >= self.max_episode_steps
        self._obs = nxt
        return obs.astype(self._dtype), reward, terminated, truncated, {}


class ModelVectorEnv(VectorEnv):
    """`num_envs` model episodes stepped together: one native batched call per `step`, with
    gymnasium's next-step autoreset (an episode that ended is reset by the following step,
    which ignores its action and returns reward 0). `reward` and `terminated` callables, when
    given, take batches: (N × d, N × k, N × d) → N rewards and N × d → N booleans."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, model: Model, num_envs: int, initial=None, reward=None, terminated=None, max_episode_steps=None):
        if not isinstance(model, Model):
            raise ValueError("model must be a microbrl.Model (fit or load_model)")
        if int(num_envs) < 1:
            raise ValueError("num_envs must be at least 1")
        self.model = model
        self.num_envs = int(num_envs)
        self.single_observation_space, self.single_action_space = env_spaces(model.system)
        self._dtype = self.single_observation_space.dtype
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._starts = _starts(model, initial)
        _check_rules(model, reward, terminated)
        self._reward = reward
        self._terminated = terminated
        self.max_episode_steps = _spec_limit(model, max_episode_steps)
        _warn_if_endless(model, self.max_episode_steps, terminated, True)
        self._obs = None
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._ended = np.zeros(self.num_envs, dtype=bool)
        self._rng = None

    def reset(self, *, seed=None, options=None):
        seeded = _seeded(seed, self.num_envs)
        if seeded is not None:
            self._np_random, self._np_random_seed = seeded
        given = _given_starts(self.model, options, "initial_observations", self.num_envs)
        self._obs = given if given is not None else _initial(self.model, self._starts, self.np_random, self.num_envs)
        self._rng = _native.Rng(int(self.np_random.integers(0, 2**63 - 1)))
        self._steps[:] = 0
        self._ended[:] = False
        return self._obs.astype(self._dtype), {}

    def step(self, actions):
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        nxt, rewards, terminated, truncated = batched_step(self, self.single_action_space, actions, skip=self._ended)
        # Next-step autoreset: the episodes that ended at the previous step start again now.
        # (np.count_nonzero, not .any(): a few µs less on every call.)
        again = self._ended
        if np.count_nonzero(again):
            nxt[again] = _initial(self.model, self._starts, self.np_random, int(again.sum()))
            rewards[again] = 0.0
            terminated[again] = False
            truncated[again] = False
            self._steps[again] = 0
        self._ended = terminated | truncated
        self._obs = nxt
        return nxt.astype(self._dtype), rewards, terminated, truncated, {}


def register(env_id: str, model: Model, max_episode_steps=None, **env_kwargs) -> None:
    """Registers `model`'s environment with gymnasium under `env_id`, so that
    `gym.make(env_id)` (and `gym.make_vec`, SB3's `make_vec_env`) build it: a `ModelEnv` with
    `env_kwargs` (`initial`, `reward`, `terminated`) and no time limit of its own, inside the
    one TimeLimit gymnasium adds for `max_episode_steps` (default: the system's episode limit;
    none for a system without one). The model travels in the spec's kwargs, which gym.make
    deep-copies: a copy of the same model (it pickles as its file pair)."""
    if not isinstance(model, Model):
        raise ValueError("model must be a microbrl.Model (fit or load_model)")
    limit = _spec_limit(model, max_episode_steps)
    gym.register(
        env_id,
        entry_point="microbrl.envs:ModelEnv",
        kwargs={"model": model, "time_limit": False, **env_kwargs},
        max_episode_steps=limit,
    )
