"""Backends by URL scheme, python-can style: `open_backend("sim://?seed=3")`.

Each backend lives in its own module with a `from_url(params, **context)`
class method that reads its parameters, calls `params.done()` (unknown
parameters are errors) and only then opens its device; registering a new
backend is one line in `BACKENDS`.
"""

import importlib

from hal.base import UrlParams
from onboard.errors import HalError

BACKENDS = {
    "sim": "hal.sim.sim_backend:SimBackend",
    "replay": "hal.replay_backend:ReplayBackend",
    "serial": "hal.devices.serial_backend:SerialBackend",
    "v4l2": "hal.devices.v4l2_backend:V4L2Backend",
    "sicks300": "hal.devices.sicks300_backend:SickS300Backend",
    "zmq": "hal.devices.zmq_camera_backend:ZmqCameraBackend",
}


def open_backend(url: str, **context):
    """Open the backend `url` names. `context` carries what the loop already knows
    (field, seed) for backends that need it."""
    params = UrlParams(url)
    if params.scheme not in BACKENDS:
        raise HalError(f"{url}: unknown backend scheme '{params.scheme}' (known: {', '.join(f'{s}://' for s in BACKENDS)})")
    module, name = BACKENDS[params.scheme].split(":")
    return getattr(importlib.import_module(module), name).from_url(params, **context)
