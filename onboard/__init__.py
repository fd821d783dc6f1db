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
