"""Seeded fuzzing of the package's array entry points: malformed shapes, dtypes, values and
sizes never crash the interpreter or leak a Rust panic (`pyo3_runtime.PanicException`); they
either give an answer of the right shape or raise a plain Python error (ValueError,
TypeError, OverflowError) whose message is one line."""
import numpy as np
import pytest

import microbrl

CASES = 300
ALLOWED = (ValueError, TypeError, OverflowError)


def malformed(rng: np.random.Generator, rows: int, width: int):
    """One input that a caller might pass for an (rows × width) float array."""
    kind = rng.integers(12)
    if kind == 0:
        return np.zeros((rows, width + rng.integers(1, 4)))
    if kind == 1:
        return np.zeros((rows, max(width - 1, 0)))
    if kind == 2:
        return np.zeros(0)
    if kind == 3:
        return np.full((rows, width), [np.nan, np.inf, -np.inf][rng.integers(3)])
    if kind == 4:
        return rng.integers(-5, 5, size=(rows, width))  # integers
    if kind == 5:
        return np.array([["x"] * width] * rows, dtype=object)
    if kind == 6:
        return np.zeros((rows, width, 2))
    if kind == 7:
        return np.asfortranarray(rng.normal(size=(rows, width)))[:, ::-1]  # not contiguous
    if kind == 8:
        return rng.normal(size=(rows, width)) * 1e300
    if kind == 9:
        return [[float(v) for v in r] for r in rng.normal(size=(rows, width))]  # lists
    if kind == 10:
        return None
    return rng.normal(size=(rows + rng.integers(1, 3), width))  # row count mismatch


def one_line(error: BaseException) -> bool:
    return "\n" not in str(error).strip()


def call(fn, *args, **kwargs):
    try:
        out = fn(*args, **kwargs)
    except ALLOWED as e:
        assert one_line(e), f"{fn.__name__}: {e!r}"
        return None
    except BaseException as e:  # a panic surfaces as pyo3's PanicException (a BaseException)
        pytest.fail(f"{fn.__name__} raised {type(e).__name__}: {e}")
    return out


@pytest.fixture(scope="module")
def model(traces):
    return microbrl.fit("darmdn:3", f"{traces['pendulum']}.parquet", set={"epochs": 2}, seed=1, fit_attempts=1, keep_unhealthy=True)


def test_model_calls_refuse_malformed_arrays_cleanly(model):
    rng = np.random.default_rng(2026)
    d, a = model.system.observation_dim, 1
    good_o, good_a = np.zeros((5, d)), np.zeros((5, a))
    for _ in range(CASES):
        rows = int(rng.integers(1, 6))
        which = rng.integers(3)
        o = malformed(rng, rows, d) if which != 1 else np.zeros((rows, d))
        act = malformed(rng, rows, a) if which != 0 else np.zeros((rows, a))
        for fn in (model.predict_mean, model.sample):
            out = call(fn, o, act, seed=3) if fn is model.sample else call(fn, o, act)
            if out is not None:
                assert out.shape == (np.asarray(o).shape[0], d) and np.isfinite(out).all()
        out = call(model.log_density, good_o, good_a, malformed(rng, 5, d))
        if out is not None:
            assert out.shape == (5,)
        bad = malformed(rng, int(rng.integers(1, 4)), a)
        # As one start's L steps where the values allow that shape; as they are otherwise.
        if isinstance(bad, np.ndarray) and bad.size and bad.size % a == 0 and bad.dtype != object:
            bad = bad.reshape(1, -1, a)
        out = call(model.rollout, good_o[:1], bad, seed=1)
        if out is not None:
            assert out.shape[0] == 1 and out.shape[2] == d and np.isfinite(out).all()


def test_environments_and_planners_refuse_malformed_actions_cleanly(model):
    rng = np.random.default_rng(7)
    env = microbrl.ModelEnv(model)
    env.reset(seed=0)
    vec = microbrl.ModelVectorEnv(model, 4)
    vec.reset(seed=0)
    planner = microbrl.Planner("rs:8,horizon=3", model)
    planner.reset(0)
    system = microbrl.System("pendulum")
    system.reset(0)
    for _ in range(CASES // 3):
        bad = malformed(rng, 1, 1)
        out = call(env.step, bad if bad is None else np.asarray(bad, dtype=object).reshape(-1)[:2])
        if out is not None:
            assert out[0].shape == env.observation_space.shape
        call(vec.step, malformed(rng, 4, 1))
        call(planner.plan, malformed(rng, 1, 3))
        call(system.step, malformed(rng, 1, 1))
        call(system.reward, malformed(rng, 3, 3), malformed(rng, 3, 1), malformed(rng, 3, 3))
