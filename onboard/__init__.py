"""legged-mcl on-board code: the localization filter, its models and the runtime.

Only numpy, pyserial, pyzmq and msgpack may be imported here (the robot has
nothing else); never `tools/` or `calib/`.
"""

__version__ = "0.1.0"
