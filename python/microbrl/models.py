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
) -> Model:
    """Trains `model` (`darmdn:10`, `pets@reference`, …) on the trace at `trace` with the
    preset keys in `set` overridden: bit for bit `mbrl train --model M --trace T --set … --seed S`.

    Like `mbrl train`, the fit is health-checked on its own rows and a failed fit retried
    from a derived seed, `fit_attempts` fits in all; when none passes,
    `microbrl.UnhealthyFitError` (a `RuntimeError`) names the check that failed, unless
    `keep_unhealthy` keeps the last one (marked in `Model.health`)."""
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
