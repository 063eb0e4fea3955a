"""A trained model as a Stable-Baselines3 `VecEnv`: N model episodes stepped in one native
batched call, for SB3's agents (PPO, SAC, …) trained inside a learned model, where a
`DummyVecEnv` of N `ModelEnv`s makes N native calls a step.

SB3's conventions, not gymnasium's: `reset()` returns the observations only (seeds come from
`seed()` and apply at the next reset), `step_wait()` returns (obs, rewards, dones, infos), and
an episode that ends is reset in the same step: its final observation is in
`infos[i]["terminal_observation"]`, `infos[i]["TimeLimit.truncated"]` says whether the time
limit ended it rather than the system's termination rule, and the returned observation is the
next episode's first. The step itself is `ModelVectorEnv`'s (the model's draw, the system's
reward and termination rule or the callables given, angles wrapped and bounded observables
clipped), and so are `initial`, `reward`, `terminated` and `max_episode_steps`.

Needs `stable-baselines3` (`pip install microbrl[sb3]`); `import microbrl` does not.
"""
from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from ._load import _native
from .envs import _check_rules, _initial, _seeded, _spec_limit, _starts, _warn_if_endless, batched_step, env_spaces
from .models import Model


class ModelVecEnv(VecEnv):
    """`ModelVecEnv(model, num_envs, initial=None, reward=None, terminated=None,
    max_episode_steps=None)`; `reward` and `terminated` take batches as in `ModelVectorEnv`."""

    render_mode = None

    def __init__(self, model: Model, num_envs: int, initial=None, reward=None, terminated=None, max_episode_steps=None):
        if not isinstance(model, Model):
            raise ValueError("model must be a microbrl.Model (fit or load_model)")
        if int(num_envs) < 1:
            raise ValueError("num_envs must be at least 1")
        self.model = model
        self._starts = _starts(model, initial)
        _check_rules(model, reward, terminated)
        self._reward = reward
        self._terminated = terminated
        self.max_episode_steps = _spec_limit(model, max_episode_steps)
        _warn_if_endless(model, self.max_episode_steps, terminated, True)
        super().__init__(int(num_envs), *env_spaces(model.system))
        self._dtype = self.observation_space.dtype
        self._np_random = np.random.default_rng()
        self._obs = None
        self._actions = None
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._rng = None

    def reset(self):
        seeded = _seeded(self._seeds, self.num_envs)
        if seeded is not None:
            self._np_random = seeded[0]
        self._reset_seeds()
        self._reset_options()
        self._obs = _initial(self.model, self._starts, self._np_random, self.num_envs)
        self._rng = _native.Rng(int(self._np_random.integers(0, 2**63 - 1)))
        self._steps[:] = 0
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._obs.astype(self._dtype)

    def step_async(self, actions) -> None:
        self._actions = actions

    def step_wait(self):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        nxt, rewards, terminated, truncated = batched_step(self, self.action_space, self._actions)
        dones = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        obs = nxt
        ended = np.flatnonzero(dones)
        if ended.size:
            obs = nxt.copy()
            for i in ended:
                infos[i]["terminal_observation"] = nxt[i].astype(self._dtype)
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            obs[ended] = _initial(self.model, self._starts, self._np_random, ended.size)
            self._steps[ended] = 0
        self._obs = obs
        return obs.astype(self._dtype), rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self._obs = None

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices

    # The N episodes share one model and one set of settings: an attribute is the same for
    # every index, and there are no per-env objects to call methods on or wrap.
    def get_attr(self, attr_name: str, indices=None):
        value = getattr(self, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        raise AttributeError(f"ModelVecEnv has no per-env objects: {method_name} cannot be called on them")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._indices(indices)]
