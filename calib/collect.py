"""Collecting calibration samples on the robot (`legged-mcl calib collect`):
the robot stands at a tape-measured distance from a landmark; the tool reads
camera frames from the HAL backend and averages what vision measures.

`measure` is the pure part: it polls a backend until `frames` sightings of
the landmark (with a distance) arrived or `max_polls` polls passed, and
returns a robust average: the median of the distances, their spread (1.4826
x the median absolute deviation, m), how many were used and the median
bearing. Frames that miss the landmark, or report it without a distance
(cut by the image border), are skipped, which is what makes it robust to
missed frames; the median makes it robust to outliers.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    distance: float  # m, median raw (uncorrected) distance
    spread: float  # m, robust standard deviation
    count: int  # sightings used
    bearing: float  # rad, median


def sightings(records, landmark, camera):
    """(distance, bearing) of `landmark` in the camera records among `records`
    (`camera` an onboard.vision.detector.CameraReader)."""
    out = []
    for rec in records:
        out += [(o["distance"], o["bearing"]) for o in camera.observations(rec) or ()
                if o.get("landmark") == landmark and isinstance(o.get("distance"), (int, float))]
    return out


def measure(backend, landmark, camera, frames=30, max_polls=300, pace=lambda: None):
    """A Measurement of `landmark`, or None when it was seen fewer than frames / 3 times
    in `max_polls` polls. `pace()` is called after each poll: a real robot's backend
    returns at once with what has arrived, so the caller waits a frame's period there
    (300 polls: 10 s at 30 Hz); a simulator steps once per poll and needs no wait."""
    seen = []
    for _ in range(max_polls):
        seen += sightings(backend.poll(), landmark, camera)
        if len(seen) >= frames:
            break
        pace()
    if len(seen) < max(1, frames // 3):
        return None
    d = np.array([s[0] for s in seen[:frames]], float)
    b = np.array([s[1] for s in seen[:frames]], float)
    med = float(np.median(d))
    return Measurement(med, float(1.4826 * np.median(np.abs(d - med))), int(d.size), float(np.median(b)))
