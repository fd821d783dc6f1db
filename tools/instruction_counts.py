"""Instruction counts with callgrind that mean the same on every host.

A count is the difference of two runs, N and 2N cycles over an input that N
divides, so start-up cancels and both see the same content. The counted
process runs pinned, as every on-board process pins itself (onboard.pinned_kernels):
numpy's runtime SIMD dispatch is switched off (`NPY_ENABLE_CPU_FEATURES` naming only
a baseline feature), so it runs
its baseline kernels (SSE up to 4.2 on x86-64, NEON on ARM64: the 128-bit
vectors a 576 MHz ARM core has) whatever the host's CPU offers; BLAS runs
one thread with its SSE4.2 (Nehalem) kernels on x86-64 (OpenBLAS dispatches
on the CPU by itself: `OPENBLAS_CORETYPE`). `host_lines()` says what the count ran on, so two hosts'
figures can be compared: docs/performance.md has what moves them.
"""

import os
import platform
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile

import numpy as np

from onboard import pinned_kernels
from onboard.runtime.machine import cpu_name
from onboard.errors import LeggedMclError


def numpy_simd():
    """(baseline, dispatch targets, features this host enables) of numpy's build."""
    try:
        from numpy._core import _multiarray_umath as umath  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import _multiarray_umath as umath
    enabled = [k for k, v in umath.__cpu_features__.items() if v]
    return list(umath.__cpu_baseline__), list(umath.__cpu_dispatch__), enabled


def pinned_env():
    """The environment a counted process runs in: the kernels every on-board process pins
    itself to (onboard.pinned_kernels: numpy's baseline, OpenBLAS's baseline core, one
    thread), and one hash seed (one set/dict order every run)."""
    return dict(pinned_kernels(os.environ), PYTHONHASHSEED="0")


def valgrind_version():
    try:
        return subprocess.run(["valgrind", "--version"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "none"


def host_lines():
    """What an instruction count ran on: CPU, interpreter build, numpy and its SIMD, valgrind
    (a distribution's interpreter may be built with PGO and LTO without saying so in its configure flags)."""
    baseline, dispatch, enabled = numpy_simd()
    config = sysconfig.get_config_var("CONFIG_ARGS") or ""
    flags = [f for f in ("--enable-optimizations", "--with-lto", "--enable-shared") if f in config]
    offered = [f for f in dispatch if f in enabled]
    return [f"host: {cpu_name()} ({platform.machine()}), {os.cpu_count()} cores",
            f"python {platform.python_version()} {platform.python_implementation()} {sys.executable} "
            f"({platform.python_compiler()}, {platform.python_build()[1]}; configure {' '.join(flags) or 'defaults'}); "
            f"numpy {np.__version__}, SIMD baseline {' '.join(baseline) or 'none'}; dispatch "
            f"{' '.join(offered) or 'none'} offered by this CPU, all pinned off (NPY_ENABLE_CPU_FEATURES: baseline only); "
            f"BLAS one thread{', Nehalem kernels' if 'OPENBLAS_CORETYPE' in pinned_env() else ''}",
            f"{valgrind_version()}, callgrind, instructions of the whole process, (I(2N) - I(N)) / N"]


def _callgrind_cmd(cmd, out):
    return ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}"] + cmd


def _collected(res):
    m = re.search(r"Collected\s*:\s*(\d+)", res.stderr)
    if res.returncode != 0 or not m:
        raise LeggedMclError(f"callgrind run failed: {res.stderr.strip().splitlines()[-1:]}")
    return int(m.group(1))


def callgrind_total(cmd):
    """Instructions callgrind counts for a whole command run pinned (one-line error if it fails)."""
    return callgrind_totals([cmd])[0]


def callgrind_totals(cmds):
    """`callgrind_total` of each command, run side by side (one process per core at most)."""
    with tempfile.TemporaryDirectory() as tmp:
        results, width = [], max(1, min(len(cmds), os.cpu_count() or 1))
        for start in range(0, len(cmds), width):
            procs = [subprocess.Popen(_callgrind_cmd(c, f"{tmp}/cg{start + i}.out"), stdout=subprocess.DEVNULL,
                                      stderr=subprocess.PIPE, text=True, env=pinned_env())
                     for i, c in enumerate(cmds[start:start + width])]
            for p in procs:
                _, err = p.communicate()
                results.append(_collected(subprocess.CompletedProcess(p.args, p.returncode, "", err)))
        return results


def available():
    """Whether valgrind is there to count with."""
    return shutil.which("valgrind") is not None


def differenced(make_cmd, n, quiet=False):
    """(I(2n) - I(n)) / n for a command taking a cycle count: start-up cancels. Prints the host first."""
    if not available():
        raise LeggedMclError("valgrind not found (apt-get install valgrind)")
    if not quiet:
        print("\n".join(host_lines()), flush=True)
    totals = callgrind_totals([make_cmd(n), make_cmd(2 * n)])
    if not quiet:
        for cycles, total in zip((n, 2 * n), totals):
            print(f"  {cycles} cycles: {total:,} instructions", flush=True)
    return (totals[1] - totals[0]) / n
