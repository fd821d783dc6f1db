"""A distance calibration fitted on a separate simulated calibration run.

The correction the FA conditions need is fitted the way a team would on a
real field: the robot walks about, its raw distances are paired with the true
distances, and a cubic is fitted. It never reads the simulator's bias formula.
"""

from calib.fit import fit_polynomial
from calib.samples import as_arrays, samples_from_records
from hal.sim.scenarios import simulate
from hal.sim.simulator import SimConfig

CALIBRATION_SEED = 1_000_003  # a run of its own, apart from any evaluation seed


def simulated_calibration(field, sim_cfg=SimConfig(), seconds=120.0, seed=CALIBRATION_SEED, degree=3,
                          camera="landmarks"):
    """Fit eq. 11 on a simulated random walk of `seconds`; returns a DistanceCorrection.
    camera="frames": on the distances vision measures in rendered frames."""
    records = simulate(field, "random-walk", seconds, seed=seed, sim_cfg=sim_cfg, camera=camera)
    cal, _ = fit_polynomial(*as_arrays(samples_from_records(records, field)), degree=degree)
    return cal
