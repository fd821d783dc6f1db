"""legged-mcl on-board code: the localization filter, its models and the runtime.

Only numpy, pyserial, pyzmq and msgpack may be imported here (the robot has
nothing else); never `tools/` or `calib/`.
"""

import os
import platform

# The numeric kernels, pinned before numpy loads (this package is imported first by
# `python -m onboard` and by the `legged-mcl` CLI), so that a replay of a robot's log is
# the robot's run bit for bit on any CPU of the architecture (docs/architecture.md):
# numpy's exp, log, sin, arctan2 ... and BLAS's dot products dispatch on the CPU, and
# their kernels round differently.
BASELINE_NAME = {"x86_64": "X86_V2", "AMD64": "X86_V2", "aarch64": "ASIMD", "arm64": "ASIMD"}
BLAS_CORE = {"x86_64": "Nehalem", "AMD64": "Nehalem", "aarch64": "ARMV8", "arm64": "ARMV8"}


def pinned_kernels(environ, machine=None):
    """The environment that pins numpy and BLAS to their baseline kernels, from `environ`:
    - numpy: NPY_ENABLE_CPU_FEATURES naming only a baseline feature turns every dispatched
      target off (numpy >= 2.0; it refuses NPY_DISABLE_CPU_FEATURES beside it, so that goes);
    - OpenBLAS: its kernels for the architecture's baseline core (OPENBLAS_CORETYPE), MKL
      its bitwise-reproducible mode (MKL_CBWR=COMPATIBLE);
    - one thread each: the filter's arrays are small, extra threads only steal the loop's CPU."""
    machine = machine or platform.machine()
    env = {k: v for k, v in environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
    env["NPY_ENABLE_CPU_FEATURES"] = BASELINE_NAME.get(machine, "BASELINE")
    if machine in BLAS_CORE:
        env["OPENBLAS_CORETYPE"] = BLAS_CORE[machine]
    env["MKL_CBWR"] = "COMPATIBLE"
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"
    return env


if "numpy" not in __import__("sys").modules:  # too late once numpy is loaded (a library user's process)
    _pinned = pinned_kernels(os.environ)
    os.environ.pop("NPY_DISABLE_CPU_FEATURES", None)
    os.environ.update(_pinned)

__version__ = "0.1.0"


def without_openssl():
    """Keep hashlib's OpenSSL binding out of this process (call it before numpy is
    imported). Nothing on board uses OpenSSL (CURVE is libsodium's, hashes come from
    Python's own modules), but numpy.random imports `secrets`, and with it the binding:
    3.3 MB of libcrypto resident out of the loop's 48 MB. hashlib and hmac fall back to
    Python's built-in hashes. `python -m onboard` (what the service runs) and the soak
    (which measures the loop's memory) call it; a process that imports onboard as a
    library keeps its OpenSSL."""
    import sys

    sys.modules.setdefault("_hashlib", None)
