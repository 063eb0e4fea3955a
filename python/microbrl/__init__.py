"""microbrl: mbrl from Python.

mbrl's systems, trained models and planners behind NumPy float64 arrays, its model
environments as standard gymnasium environments, and its traces and tables as polars frames.
"""
from ._load import _native  # first: pins the CPU kernels, imports torch, then the extension

from .systems import System, systems
from .models import Model, Rng, fit, fit_arrays, load_model
from .planners import Planner, episode_seeds
from .frames import open_trace, read_loop, read_metrics
from .envs import ModelEnv, ModelVectorEnv, register
from .cli import run

__version__ = _native.__version__
UnhealthyFitError = _native.UnhealthyFitError

__all__ = [
    "System",
    "systems",
    "Model",
    "Rng",
    "fit",
    "fit_arrays",
    "load_model",
    "Planner",
    "episode_seeds",
    "open_trace",
    "read_metrics",
    "read_loop",
    "ModelEnv",
    "ModelVectorEnv",
    "register",
    "run",
    "set_threads",
    "UnhealthyFitError",
]

set_threads = _native.set_threads
