"""Systems: the built-in simulators, gymnasium environments through the bridge (`gym:ENV_ID`)
and logged systems (`log:NAME`, once a trace or model of it was opened), with their spec as a
dict and their spaces as gymnasium spaces."""
from __future__ import annotations

import json

import numpy as np
from gymnasium import spaces

from ._load import _native


def systems() -> list[str]:
    """The built-in systems' names."""
    return list(_native.system_names())


def rows(values, width: int, what: str) -> np.ndarray:
    """`values` as a C-contiguous float64 array of `width` columns (one row may be 1-D)."""
    a = np.asarray(values, dtype=np.float64)
    if a.ndim == 1:
        a = a.reshape(1, -1) if width != 1 or a.size == 1 else a.reshape(-1, 1)
    if a.ndim != 2:
        raise ValueError(f"{what} must be 1-D or 2-D, got shape {a.shape}")
    if a.shape[1] != width:
        raise ValueError(f"{what} has {a.shape[1]} columns, expected {width}")
    return np.ascontiguousarray(a)


def observation_space(spec: dict) -> spaces.Box:
    """A Box over the observables: their declared bounds, ±inf where they have none, [−π, π]
    for angles (mbrl keeps every angle in [−π, π))."""
    low, high = [], []
    for o in spec["observables"]:
        if o["kind"] == "angle":
            lo, hi = -np.pi, np.pi
        else:
            lo, hi = o.get("low", -np.inf), o.get("high", np.inf)
        low.append(lo)
        high.append(hi)
    return spaces.Box(np.array(low, dtype=np.float64), np.array(high, dtype=np.float64), dtype=np.float64)


def action_space(spec: dict) -> spaces.Space:
    """Discrete(n) for a discrete action (the index), a float64 Box otherwise."""
    a = spec["action"]
    if a["type"] == "discrete":
        return spaces.Discrete(len(a["values"]))
    return spaces.Box(np.array(a["low"], dtype=np.float64), np.array(a["high"], dtype=np.float64), dtype=np.float64)


def action_rows(space: spaces.Space, actions, n: int | None = None) -> np.ndarray:
    """Actions as mbrl takes them: an N × 1 column of indices for a discrete space, N × k
    values for a box."""
    if (
        type(actions) is np.ndarray
        and actions.dtype == np.float64
        and actions.ndim == 2
        and actions.flags.c_contiguous
        and not isinstance(space, spaces.Discrete)
        and actions.shape[1] == space.shape[0]
        and (n is None or actions.shape[0] == n)
    ):
        # The common case, already in mbrl's layout: no conversion, no copy (a model
        # environment's per-step Python is what an agent pays on every call).
        return actions
    if isinstance(space, spaces.Discrete):
        a = np.asarray(actions)
        if a.dtype.kind not in "iuf" and a.dtype != np.bool_:
            raise ValueError(f"a discrete action must be an integer index, got {a.dtype}")
        a = a.astype(np.float64).reshape(-1, 1)
    else:
        a = rows(actions, space.shape[0], "actions")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{a.shape[0]} actions for {n} observations")
    return np.ascontiguousarray(a)


class System:
    """A system by name: `acrobot`, `pendulum`, …, `gym:Pendulum-v1`, or `log:NAME`.

    `spec` is the system's spec as mbrl writes it into traces; `reset(seed)` and `step(action)`
    run one live episode (gymnasium's contract); `reward` and `terminated` apply the system's
    rules to batches of rows.
    """

    def __init__(self, name: str):
        self._native = _native.NativeSystem(name)
        self.spec = json.loads(self._native.spec_json)
        self.observation_space = observation_space(self.spec)
        self.action_space = action_space(self.spec)

    @classmethod
    def _of(cls, native_system_name: str, spec_json: str) -> "System":
        s = cls.__new__(cls)
        s._native = _native.NativeSystem(native_system_name)
        s.spec = json.loads(spec_json)
        s.observation_space = observation_space(s.spec)
        s.action_space = action_space(s.spec)
        return s

    @property
    def name(self) -> str:
        return self._native.name

    @property
    def observation_dim(self) -> int:
        return len(self.spec["observables"])

    @property
    def observation_names(self) -> list[str]:
        return [o["name"] for o in self.spec["observables"]]

    @property
    def has_simulator(self) -> bool:
        return self._native.has_simulator

    @property
    def has_reward_rule(self) -> bool:
        """False for a logged system (its rewards were computed at import) and for a
        gymnasium environment whose reward mbrl does not know (`reward` then gives NaN)."""
        return self._native.has_reward_rule

    @property
    def has_termination_rule(self) -> bool:
        """False for a gymnasium environment whose rules mbrl does not know (`terminated`
        then never fires, whatever the environment would do)."""
        return self._native.has_termination_rule

    def reset(self, seed: int) -> np.ndarray:
        return np.array(self._native.reset(int(seed)))

    def step(self, action):
        """One step: (observation, reward, terminated, truncated)."""
        a = action_rows(self.action_space, action, 1)[0]
        obs, reward, terminated, truncated = self._native.step(a)
        return np.array(obs), reward, terminated, truncated

    def state(self) -> np.ndarray:
        return np.array(self._native.state())

    def reward(self, observations, actions, next_observations) -> np.ndarray:
        d = self.observation_dim
        o = rows(observations, d, "observations")
        return self._native.reward(o, action_rows(self.action_space, actions, o.shape[0]), rows(next_observations, d, "next_observations"))

    def terminated(self, observations) -> np.ndarray:
        return self._native.terminated(rows(observations, self.observation_dim, "observations"))

    def initial_observations(self, seeds) -> np.ndarray:
        """First observations of episodes reset from `seeds` (built-in simulators)."""
        return self._native.initial_observations([int(s) for s in np.atleast_1d(seeds)])

    def __repr__(self) -> str:
        return f"System({self.name!r})"
