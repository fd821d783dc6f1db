"""Counted processes run pinned: numpy's SIMD dispatch off, one BLAS thread, one hash seed."""

import subprocess
import sys

from tools.instruction_counts import host_lines, pinned_env


def test_a_pinned_child_runs_numpys_baseline_kernels_only():
    probe = ("import numpy._core._multiarray_umath as u; "  # numpy first: the environment alone pins it
             "print(' '.join(f for f in u.__cpu_dispatch__ if u.__cpu_features__[f]))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=pinned_env(), check=True)
    assert out.stdout.strip() == ""  # no dispatch target left enabled
    env = pinned_env()
    assert "NPY_DISABLE_CPU_FEATURES" not in env  # numpy refuses it beside NPY_ENABLE_CPU_FEATURES
    assert env["PYTHONHASHSEED"] == "0" and env["OPENBLAS_NUM_THREADS"] == "1"
    import platform

    if platform.machine() == "x86_64":
        assert env["OPENBLAS_CORETYPE"] == "Nehalem"  # BLAS's own CPU dispatch pinned too


def test_host_lines_say_what_the_count_ran_on():
    import numpy as np

    text = "\n".join(host_lines())
    assert f"numpy {np.__version__}" in text and "SIMD baseline" in text and "callgrind" in text
    assert sys.executable in text
