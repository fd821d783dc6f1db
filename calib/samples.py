"""(measured, actual) distance pairs from logs that carry ground truth."""

import math

import numpy as np


def samples_from_records(records, field):
    """Pair every observation with a distance with the true distance from the
    latest truth pose to the landmark it names. Returns (landmark ids, measured,
    actual) arrays."""
    truth = None
    ids, measured, actual = [], [], []
    for rec in records:
        if rec["type"] == "truth":
            truth = (rec["x"], rec["y"])
        elif rec["type"] == "landmarks" and truth is not None:
            for o in rec["observations"]:
                i = field.index.get(o["landmark"])
                if i is None or o.get("distance") is None:
                    continue
                lm = field.landmarks[i]
                ids.append(lm.id)
                measured.append(o["distance"])
                actual.append(math.hypot(lm.x - truth[0], lm.y - truth[1]))
    return np.array(ids), np.array(measured, float), np.array(actual, float)
