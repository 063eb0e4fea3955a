"""The extension shares the venv's libtorch: one copy in the process, found relative to the
extension, nothing of the build machine baked in."""
import subprocess
import sys
from pathlib import Path

import microbrl


def test_one_libtorch_in_the_process_and_it_is_the_venvs():
    import torch

    maps = Path("/proc/self/maps").read_text().splitlines()
    libs = {line.split()[-1] for line in maps if "libtorch_cpu.so" in line or "libc10.so" in line}
    torch_lib = (Path(torch.__file__).parent / "lib").resolve()
    assert {Path(p).name for p in libs} == {"libtorch_cpu.so", "libc10.so"}, libs
    assert all(Path(p).resolve().parent == torch_lib for p in libs), libs


def test_the_extension_finds_libtorch_relative_to_itself():
    so = Path(microbrl._native.__file__)
    dynamic = subprocess.run(["readelf", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    runpath = [line for line in dynamic.splitlines() if "RUNPATH" in line or "RPATH" in line]
    assert len(runpath) == 1 and "[$ORIGIN/../torch/lib]" in runpath[0], runpath
    assert (so.parent.parent / "torch" / "lib" / "libtorch_cpu.so").exists()


def test_import_in_a_fresh_interpreter_pins_the_cli_kernels():
    code = "import os, microbrl; print(os.environ['ATEN_CPU_CAPABILITY'], os.environ['MKL_CBWR'])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env={"PATH": "/usr/bin:/bin"}).stdout
    flags = Path("/proc/cpuinfo").read_text()
    want = "avx2 AVX2,STRICT" if " avx2" in flags and " fma" in flags else None
    if want:
        assert out.strip() == want


def test_kernels_the_cpu_lacks_are_an_import_error_not_a_crash():
    # What the CPU has is read here from /proc/cpuinfo, beside the package's own reading.
    line = next((l for l in Path("/proc/cpuinfo").read_text().splitlines() if l.startswith("flags")), "")
    flags = set(line.split(":", 1)[-1].split())
    code = "import microbrl, torch; print(float(torch.ones(3).tanh().sum()))"
    env = {"PATH": "/usr/bin:/bin", "ATEN_CPU_CAPABILITY": "avx512"}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    if {"avx512f", "avx512vl", "avx512bw", "avx512dq", "fma"} <= flags:
        assert run.returncode == 0, run.stderr
    else:
        assert run.returncode == 1, (run.returncode, run.stderr)
        assert "ImportError: ATEN_CPU_CAPABILITY=avx512" in run.stderr and "this CPU does not have" in run.stderr


def test_the_declared_gymnasium_has_what_the_package_imports():
    # microbrl.envs imports gymnasium.vector.AutoresetMode, which gymnasium 1.1.0 introduced:
    # the installed distribution must not admit a gymnasium without it.
    from importlib.metadata import requires

    from packaging.requirements import Requirement

    import gymnasium.vector

    assert hasattr(gymnasium.vector, "AutoresetMode")
    declared = [Requirement(r) for r in requires("microbrl") if Requirement(r).name == "gymnasium"]
    assert len(declared) == 1, declared
    versions = declared[0].specifier
    assert "1.1.0" in versions and "1.0.0" not in versions and "1.0.99" not in versions, versions
