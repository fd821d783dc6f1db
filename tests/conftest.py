import functools

import pytest

from onboard.field import load_field


@pytest.fixture(scope="session")
def field():
    return load_field()


@functools.lru_cache(maxsize=None)
def _calibration():
    from tools.sim_calibration import simulated_calibration

    return simulated_calibration(load_field())


@pytest.fixture(scope="session")
def calibration():
    """The FA conditions' correction, fitted on a separate simulated calibration run."""
    return _calibration()
