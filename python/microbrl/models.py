"""Trained models: `fit` one on a trace or `load_model` a saved one; predict, sample, score
densities and roll out futures over batches of NumPy rows."""
from __future__ import annotations

import json
import os
import tempfile

import numpy as np

from ._load import _native
from .systems import System, action_rows, rows


def _rng(rng=None, seed=None):
    if rng is not None and seed is not None:
        raise ValueError("give rng or seed, not both")
    if rng is None:
        return _native.Rng(0 if seed is None else int(seed))
    if not isinstance(rng, _native.Rng):
        raise ValueError("rng must be a microbrl.Rng (mbrl's seeded generator)")
    return rng


Rng = _native.Rng


def _overrides(settings) -> list[str]:
    if settings is None:
        return []
    if not isinstance(settings, dict):
        raise ValueError("set must be a dict of preset keys to values, e.g. {'epochs': 10}")
    out = []
    for k, v in settings.items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        out.append(f"{k}={v}")
    return out


class Model:
    """A trained system model of `system`: its `name` (`darmdn:10`), `family`, `sidecar`
    (the JSON written beside its weights) and the calls below. Rows are float64 N × d."""

    def __init__(self, native):
        self._native = native
        self.system = System._of(native.system_name, native.system_spec_json)

    @property
    def name(self) -> str:
        return self._native.name

    @property
    def family(self) -> str:
        return self._native.family

    @property
    def sidecar(self) -> dict:
        return json.loads(self._native.sidecar_json)

    @property
    def health(self) -> dict | None:
        """The fit's health checks (`attempts`, one per fit, and `kept_unhealthy`), as in
        the sidecar; None for a closed-form model or one saved before the checks existed."""
        return (self.sidecar.get("training") or {}).get("health")

    @property
    def deterministic(self) -> bool:
        return self._native.deterministic

    @property
    def density(self) -> str:
        """'exact', 'kde' or 'none'."""
        return self._native.density

    @property
    def closed(self) -> bool:
        return self._native.closed

    def close(self) -> None:
        self._native.close()

    def save(self, path) -> None:
        self._native.save(os.fspath(path))

    def _inputs(self, observations, actions):
        o = rows(observations, self.system.observation_dim, "observations")
        return o, action_rows(self.system.action_space, actions, o.shape[0])

    def predict_mean(self, observations, actions) -> np.ndarray:
        return self._native.predict_mean(*self._inputs(observations, actions))

    def sample(self, observations, actions, rng=None, seed=None) -> np.ndarray:
        """One draw per row, from `rng` (a `microbrl.Rng`, advanced) or a fresh `seed`."""
        return self._native.sample(*self._inputs(observations, actions), _rng(rng, seed))

    def log_density(self, observations, actions, next_observations) -> np.ndarray:
        o, a = self._inputs(observations, actions)
        x = rows(next_observations, self.system.observation_dim, "next_observations")
        return self._native.log_density(o, a, x)

    def rollout(self, observations, actions, rng=None, seed=None) -> np.ndarray:
        """Futures: N starts (N × d) and N × L actions (N × L × k for a box) give
        N × (L + 1) × d observations, starts included."""
        o = rows(observations, self.system.observation_dim, "observations")
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim == 2:
            a = a[:, :, None]
        if a.ndim != 3:
            raise ValueError(f"actions must be N × L (× k), got shape {a.shape}")
        return self._native.rollout(o, np.ascontiguousarray(a), _rng(rng, seed))

    def transition(self, observations, actions, rng):
        """One batched environment step, stateless: from N observations (N × d) and N
        actions, the model's next observations (a draw from `rng`, a `microbrl.Rng`, advanced;
        the mean for a deterministic model; angles wrapped and bounded observables clipped
        into their bounds, as the environments step), the system's reward of each step and
        whether it terminated: `(next N × d, rewards N, terminated N)`. The model
        environments are built on it; a Dyna or MBPO loop may call it directly."""
        return self._native.transition(*self._inputs(observations, actions), rng)

    def predictive_std(self, observations, actions, next_observations) -> np.ndarray:
        """The spread of each row's predicted step (N × d): per dimension the standard
        deviation of the model's predictive distribution given the observation, the action and
        `next_observations`' earlier dimensions (the conditional an autoregressive model draws
        from); a mixture's or ensemble's whole spread; zero for a deterministic model."""
        o, a = self._inputs(observations, actions)
        x = rows(next_observations, self.system.observation_dim, "next_observations")
        return self._native.predictive_std(o, a, x)

    def branched_rollout(self, starts, policy, horizon: int, rng=None, seed=None, reward=None, terminated=None) -> dict:
        """MBPO-style branched rollouts: from each of M real states `starts` (M × d, e.g. a
        replay buffer's sample), `horizon` steps of `policy` (a callable from an M × d batch
        of observations to M actions) inside the model, in one batched call per step.

        Returns a dict of arrays: `observations` M × (horizon + 1) × d (the starts first),
        `actions` M × horizon × k, `rewards` and `terminated` M × horizon, `mask` M × horizon
        (True where the step was taken: a row stops at its first termination, and its later
        entries repeat its last observation with reward 0), and `std` M × horizon × d, each
        step's predictive spread (`predictive_std`), from which MOPO's penalty or MBPO's
        uncertainty filter is a line. Each step is `transition`'s (draws from `rng` or
        `seed`); `reward(obs, act, next)` and `terminated(next)` take batches and replace the
        system's rules when given."""
        horizon = int(horizon)
        if horizon < 1:
            raise ValueError("horizon must be at least 1")
        g = _rng(rng, seed)
        system = self.system
        if reward is None and not system.has_reward_rule:
            raise ValueError(f"{system.name} has no reward rule of its own: give reward=")
        if terminated is None and not system.has_termination_rule:
            raise ValueError(f"{system.name} has no termination rule of its own: give terminated=")
        obs = rows(starts, system.observation_dim, "starts").copy()
        if not np.isfinite(obs).all():
            raise ValueError("starts must be finite")
        m, d = obs.shape
        k = 1 if system.spec["action"]["type"] == "discrete" else len(system.spec["action"]["names"])
        out_obs = np.empty((m, horizon + 1, d))
        out_act = np.zeros((m, horizon, k))
        out_rew = np.zeros((m, horizon))
        out_term = np.zeros((m, horizon), dtype=bool)
        out_mask = np.zeros((m, horizon), dtype=bool)
        out_std = np.zeros((m, horizon, d))
        out_obs[:, 0] = obs
        alive = np.ones(m, dtype=bool)
        for t in range(horizon):
            live = np.flatnonzero(alive)
            if live.size == 0:
                out_obs[:, t + 1] = out_obs[:, t]
                continue
            here = obs[live]
            acts = np.asarray(policy(here.copy()))
            a = action_rows(system.action_space, acts, live.size)
            nxt, rew, term = self._native.transition(here, a, g)
            if reward is not None:
                rew = np.asarray(reward(here.copy(), acts, nxt.copy()), dtype=np.float64).reshape(live.size)
            if terminated is not None:
                term = np.asarray(terminated(nxt.copy()), dtype=bool).reshape(live.size)
            out_std[live, t] = self._native.predictive_std(here, a, nxt)
            out_act[live, t] = a
            out_rew[live, t] = rew
            out_term[live, t] = term
            out_mask[live, t] = True
            obs[live] = nxt
            out_obs[:, t + 1] = obs
            alive[live[term]] = False
        return {
            "observations": out_obs,
            "actions": out_act,
            "rewards": out_rew,
            "terminated": out_term,
            "mask": out_mask,
            "std": out_std,
        }

    def __reduce__(self):
        # A model is its file pair: pickled as the bytes `save` writes, so that a copy (a
        # SubprocVecEnv worker's, gym.make's deep copy of its kwargs) is the same model.
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "model")
            self.save(path)
            with open(path + ".safetensors", "rb") as w, open(path + ".json", "rb") as s:
                return (_model_from_bytes, (w.read(), s.read()))

    def __repr__(self) -> str:
        return f"Model({self.name!r} of {self.system.name!r})"


def _model_from_bytes(weights: bytes, sidecar: bytes) -> "Model":
    """The model whose `save` wrote these bytes (unpickling)."""
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "model")
        with open(path + ".safetensors", "wb") as w, open(path + ".json", "wb") as s:
            w.write(weights)
            s.write(sidecar)
        return load_model(path)


def load_model(path) -> Model:
    """Loads `PATH.safetensors` + `PATH.json` (what `mbrl train --out PATH` writes)."""
    return Model(_native.NativeModel.load(os.fspath(path)))


def fit(
    model: str,
    trace,
    set: dict | None = None,
    seed: int = 0,
    max_memory_gib: float = 8.0,
    fit_attempts: int = 3,
    keep_unhealthy: bool = False,
    system: str | None = None,
    start: Model | None = None,
) -> Model:
    """Trains `model` (`darmdn:10`, `pets@reference`, …) on the trace at `trace` with the
    preset keys in `set` overridden: bit for bit `mbrl train --model M --trace T --set … --seed S`.

    `trace` may also be a polars frame in a trace's layout (`open_trace`'s: one row per
    logged observation, `episode`, `step`, the observation and action columns), with
    `system=` naming its system; and `start=` (a `Model` of the same family and
    architecture) starts the fit from that model's weights, as the loop's warm start does
    (`set={"epochs": 50}` for a short one).

    Like `mbrl train`, the fit is health-checked on its own rows and a failed fit retried
    from a derived seed, `fit_attempts` fits in all; when none passes,
    `microbrl.UnhealthyFitError` (a `RuntimeError`) names the check that failed, unless
    `keep_unhealthy` keeps the last one (marked in `Model.health`)."""
    if start is None and isinstance(trace, (str, os.PathLike)):
        native = _native.NativeModel.fit(
            model,
            os.fspath(trace),
            _overrides(set),
            int(seed),
            float(max_memory_gib),
            int(fit_attempts),
            bool(keep_unhealthy),
        )
        return Model(native)
    if isinstance(trace, (str, os.PathLike)):
        from .frames import open_trace

        frame, info = open_trace(trace, info=True)
        system = system or info["metadata"]["system"]
    else:
        frame = trace
    if system is None:
        system = start.system.name if start is not None else None
    if system is None:
        raise ValueError("fit from a frame needs system= (the frame does not name its system)")
    sys_ = System(system)
    obs, act, nxt, episodes = _transitions_of_frame(frame, sys_)
    return fit_arrays(model, sys_.name, obs, act, nxt, episodes, set=set, seed=seed, max_memory_gib=max_memory_gib,
                      fit_attempts=fit_attempts, keep_unhealthy=keep_unhealthy, start=start)


def _transitions_of_frame(frame, system: System):
    """A trace-layout frame's transitions: within each episode (in step order), every row
    with an action and the row after it."""
    import polars as pl

    names = system.observation_names
    action_names = system.spec["action"]["names"] if "names" in system.spec["action"] else [system.spec["action"]["name"]]
    missing = [c for c in ["episode", "step", *names, *action_names] if c not in frame.columns]
    if missing:
        raise ValueError(f"the frame lacks the columns {missing} of a {system.name} trace")
    frame = frame.sort(["episode", "step"], maintain_order=True)
    obs, act, nxt, episodes = [], [], [], []
    for (episode,), g in frame.group_by(["episode"], maintain_order=True):
        o = g.select(names).to_numpy().astype(np.float64)
        a = g.select(action_names).to_numpy().astype(np.float64)
        steps = g.filter(pl.col(action_names[0]).is_not_null()).height
        obs.append(o[:steps])
        nxt.append(o[1 : steps + 1])
        act.append(a[:steps])
        episodes.extend([int(episode)] * steps)
    return np.concatenate(obs), np.concatenate(act), np.concatenate(nxt), episodes


def fit_arrays(
    model: str,
    system: str,
    observations,
    actions,
    next_observations,
    episodes=None,
    set: dict | None = None,
    seed: int = 0,
    max_memory_gib: float = 8.0,
    fit_attempts: int = 3,
    keep_unhealthy: bool = False,
    start: Model | None = None,
) -> Model:
    """Trains `model` on transitions in memory (a Dyna or MBPO loop's real data, no file):
    `observations` and `next_observations` N × d, `actions` N × k (N indices for a discrete
    action) of `system`; `episodes` gives each row's episode (rows of one episode in step
    order; default: one episode). The rows of a trace give `fit`'s model of that trace bit
    for bit. `start=` warm-starts from a `Model` of the same family and architecture."""
    sys_ = System(system)
    o = rows(observations, sys_.observation_dim, "observations")
    a = action_rows(sys_.action_space, actions, o.shape[0])
    x = rows(next_observations, sys_.observation_dim, "next_observations")
    ep = [0] * o.shape[0] if episodes is None else [int(e) for e in np.asarray(episodes).reshape(-1)]
    if start is not None and not isinstance(start, Model):
        raise ValueError("start must be a microbrl.Model")
    native = _native.NativeModel.fit_arrays(
        model,
        sys_.name,
        o,
        a,
        x,
        ep,
        _overrides(set),
        int(seed),
        float(max_memory_gib),
        int(fit_attempts),
        bool(keep_unhealthy),
        None if start is None else start._native,
    )
    return Model(native)
