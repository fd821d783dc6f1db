"""legged-mcl on-board code: the localization filter, its models and the runtime.

Only numpy, pyserial, pyzmq and msgpack may be imported here (the robot has
nothing else); never `tools/` or `calib/`.
"""

import os

# numpy's BLAS/OpenMP pools: one thread. The filter's arrays are small, so
# extra threads only steal the loop's CPU; must be set before numpy loads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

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
