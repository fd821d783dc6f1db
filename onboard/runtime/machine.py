"""What a run's floating-point results depend on, recorded in a log's header
(`machine`) so that a replay can tell whether it should reproduce the robot's
estimates bit for bit (the same arithmetic) or re-synchronize from the particle
snapshots the robot recorded (docs/log-format.md, `particles`).

The same arithmetic: the same architecture, Python, numpy build and the numpy
kernels it runs (every on-board process pins its baseline ones: onboard.pinned_kernels),
the same BLAS core and C library. The CPU's model is recorded for people, not
compared: the pinned kernels give the same results on every CPU of an architecture.
"""

import os
import platform
import sys

COMPARED = ("arch", "python", "numpy", "numpy_baseline", "numpy_dispatch", "blas_core", "libc")


def fingerprint() -> dict:
    """This process's floating-point machine, as strings and lists of strings."""
    import numpy as np

    try:
        from numpy._core import _multiarray_umath as umath  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import _multiarray_umath as umath
    features = umath.__cpu_features__
    libc = " ".join(platform.libc_ver()) or "unknown"
    return {"arch": platform.machine(), "cpu": cpu_name(), "python": sys.version.split()[0],
            "numpy": np.__version__, "numpy_baseline": list(umath.__cpu_baseline__),
            "numpy_dispatch": [t for t in umath.__cpu_dispatch__ if features.get(t)],
            "blas_core": os.environ.get("OPENBLAS_CORETYPE", "native"), "libc": libc}


def same_arithmetic(recorded, mine) -> bool:
    """Whether two fingerprints give the same floating-point results (the CPU model aside)."""
    return isinstance(recorded, dict) and all(recorded.get(k) == mine.get(k) for k in COMPARED)


def differences(recorded, mine) -> list:
    """`key: recorded -> mine` for each compared key that differs."""
    recorded = recorded if isinstance(recorded, dict) else {}
    return [f"{k}: {recorded.get(k)!r} -> {mine.get(k)!r}" for k in COMPARED if recorded.get(k) != mine.get(k)]


def cpu_name() -> str:
    """This CPU as /proc/cpuinfo names it (x86 'model name'; ARM 'Model', 'Hardware' or its
    implementer and part), else what `platform` says."""
    fields = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    if "CPU implementer" in fields:
        arm = f"CPU implementer {fields['CPU implementer']} part {fields.get('CPU part', '?')}"
    else:
        arm = None
    return (fields.get("model name") or fields.get("Model") or fields.get("Hardware") or fields.get("cpu model")
            or arm or platform.processor() or platform.machine())
