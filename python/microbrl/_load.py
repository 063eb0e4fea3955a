"""Loads the extension the way its numbers need it.

1. The CPU kernel pins of the CLI (`mbrl::determinism`): libtorch's vectorised kernels and
   MKL's BLAS on their AVX2 paths, so that the same seed gives the CLI's numbers on any x86-64
   machine. Both libraries read them once, at their first use; a user's own settings are kept.
   If torch ran tensor code before this import, the pins may come too late, and we say so.
2. torch before the extension: the extension links libtorch but carries no copy of it, and
   finds it relative to itself ($ORIGIN/../torch/lib); importing torch first means the one
   libtorch in the process is the venv's.
"""
import os
import sys
import warnings


def _cpu_flags():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


# The instruction sets each ATEN_CPU_CAPABILITY needs (as the CLI's `determinism` checks):
# libtorch trusts the variable, and one naming a set the CPU lacks kills the interpreter with
# an illegal instruction at the first tensor operation, with no message.
_CAPABILITY_NEEDS = {
    "avx512": {"avx512f", "avx512vl", "avx512bw", "avx512dq", "fma"},
    "avx2": {"avx2", "fma"},
}


def _pin_cpu_kernels():
    flags = _cpu_flags()
    asked = os.environ.get("ATEN_CPU_CAPABILITY", "").lower()
    needs = _CAPABILITY_NEEDS.get(asked)
    if needs and flags and not needs <= flags:
        raise ImportError(
            f"ATEN_CPU_CAPABILITY={asked} asks libtorch for {asked} kernels, which this CPU does not "
            "have (libtorch would stop the interpreter on an illegal instruction); unset it or name "
            "a set the CPU has"
        )
    avx2 = "avx2" in flags and "fma" in flags
    if avx2:
        os.environ.setdefault("ATEN_CPU_CAPABILITY", "avx2")
    os.environ.setdefault("MKL_CBWR", "AVX2,STRICT" if avx2 else "AUTO,STRICT")


if "torch" in sys.modules and "ATEN_CPU_CAPABILITY" not in os.environ:
    warnings.warn(
        "microbrl was imported after torch: set ATEN_CPU_CAPABILITY=avx2 MKL_CBWR=AVX2,STRICT "
        "before importing torch, or import microbrl first, to get the mbrl CLI's numbers bit for bit",
        stacklevel=3,
    )
_pin_cpu_kernels()

import torch  # noqa: E402,F401  (loads libtorch for the extension)

from . import _native  # noqa: E402
