"""Planners on a trained model or on a built-in simulator's true dynamics."""
from __future__ import annotations

import numpy as np

from ._load import _native
from .systems import System


def episode_seeds(run_seed: int, index: int) -> tuple[int, int]:
    """(reset seed, policy seed) that `mbrl record --seed RUN_SEED` gives episode `index`."""
    return _native.episode_seeds(int(run_seed), int(index))


class Planner:
    """`Planner("icem:100,horizon=30", model, system)`, or `Planner("true-rs:100", "true",
    system)` on the true dynamics. `reset(seed)` starts an episode (seeded as `mbrl record`
    seeds its planners), `plan(obs)` returns the action: an int for a discrete space, an
    array for a box."""

    def __init__(self, name: str, model, system=None):
        from .models import Model

        if isinstance(model, Model):
            system = system if system is not None else model.system
            native_model = model._native
        elif model == "true" or model is None:
            if system is None:
                raise ValueError("a true-dynamics planner needs its system")
            native_model = None
        else:
            raise ValueError("model must be a microbrl.Model or 'true'")
        if isinstance(system, str):
            system = System(system)
        self.system = system
        self._discrete = system.spec["action"]["type"] == "discrete"
        self._native = _native.NativePlanner(name, system._native, native_model)
        self._native.reset(0)

    @property
    def name(self) -> str:
        return self._native.name

    def reset(self, seed: int = 0) -> None:
        self._native.reset(int(seed))

    def plan(self, observation):
        o = np.ascontiguousarray(np.asarray(observation, dtype=np.float64).reshape(-1))
        a = self._native.plan(o)
        return int(a[0]) if self._discrete else np.array(a)

    def plan_sequence(self, observation):
        """The whole best action sequence from `observation` (horizon × k; horizon indices for
        a discrete space) and the trajectory the planner predicted for it (horizon × d, the
        particles' mean), as mbrl-lib's `plan` against `act`. Its first action is what
        `plan` would have returned; the planner's state advances the same way."""
        o = np.ascontiguousarray(np.asarray(observation, dtype=np.float64).reshape(-1))
        actions, path = self._native.plan_sequence(o)
        actions = np.array(actions)
        return (actions[:, 0].astype(int) if self._discrete else actions), np.array(path)
