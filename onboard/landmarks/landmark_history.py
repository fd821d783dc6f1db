"""Landmark history (the paper's HST, eqs. 7-10).

Each observation with a distance is kept as a 2-D vector relative to the
robot (body frame, m) and moved by the robot's own motion every cycle, so that
landmarks seen in different frames can be triangulated together. The paper
subtracts the translation only (eqs. 7-8); we apply the full planar motion
(translation and rotation), which reduces to it when the robot does not turn.
"""

import numpy as np


def shift_vectors(px, py, dx, dy, dtheta):
    """Eqs. 7-8: express body-frame vectors in the robot's frame after it moved by
    (dx, dy, dtheta) in its old frame: pos' = R(-dtheta) (pos - (dx, dy))."""
    c, s = np.cos(dtheta), np.sin(dtheta)
    ux, uy = px - dx, py - dy
    return c * ux + s * uy, -s * ux + c * uy


def expired(age, travel, turn, limits):
    """Eq. 10: True where an observation is too old (s), or the robot has walked
    (m) or turned (rad) too far since it was made. A negative age (the clock
    jumped back past it) is stale too: how old it really is, nobody knows."""
    return (age > limits.max_age) | (age < 0) | (travel > limits.max_travel) | (turn > limits.max_turn)


def merge_observations(index, px, py, conf, n_landmarks):
    """Eq. 9: per landmark, confidence-weighted mean distance D and bearing O and
    mean confidence P over its stored observations. Bearings are averaged as
    unit vectors so that +179 deg and -179 deg merge to 180 deg, not 0.
    Returns (landmarks, D, O, P) for the landmarks with at least one observation."""
    count = np.bincount(index, minlength=n_landmarks)
    psum = np.bincount(index, weights=conf, minlength=n_landmarks)
    seen = np.flatnonzero(psum > 0)
    d = np.hypot(px, py)
    o = np.arctan2(py, px)
    dsum = np.bincount(index, weights=conf * d, minlength=n_landmarks)
    csum = np.bincount(index, weights=conf * np.cos(o), minlength=n_landmarks)
    ssum = np.bincount(index, weights=conf * np.sin(o), minlength=n_landmarks)
    return seen, dsum[seen] / psum[seen], np.arctan2(ssum[seen], csum[seen]), psum[seen] / count[seen]


class LandmarkHistory:
    """Fixed-capacity store of recent landmark observations (arrays, no per-entry objects)."""

    def __init__(self, limits, n_landmarks):
        self.limits = limits
        self.n_landmarks = n_landmarks
        cap = limits.capacity
        self.valid = np.zeros(cap, dtype=bool)
        self.index = np.zeros(cap, dtype=np.intp)
        self.px = np.zeros(cap)
        self.py = np.zeros(cap)
        self.conf = np.zeros(cap)
        self.t = np.zeros(cap)
        self.travel = np.zeros(cap)
        self.turn = np.zeros(cap)

    def clear(self):
        self.valid[:] = False

    def __len__(self):
        return int(self.valid.sum())

    def move(self, dx, dy, dtheta):
        """The robot moved by a body-frame increment: shift every stored vector and
        accumulate the distance walked and angle turned since each observation."""
        self.px, self.py = shift_vectors(self.px, self.py, dx, dy, dtheta)
        self.travel += np.hypot(dx, dy)
        self.turn += abs(dtheta)

    def add(self, t, index, distance, bearing, confidence):
        """Store observations (arrays) with a distance; overwrite the oldest when full.
        A frame with more than the capacity keeps its most confident ones."""
        k = len(index)
        if k == 0:
            return
        if k > len(self.valid):
            keep = np.sort(np.argsort(-np.asarray(confidence), kind="stable")[: len(self.valid)])
            index, distance, bearing, confidence = (np.asarray(a)[keep] for a in (index, distance, bearing, confidence))
            k = len(keep)
        free = np.flatnonzero(~self.valid)
        if len(free) < k:
            oldest = np.argsort(np.where(self.valid, self.t, -np.inf))
            free = np.concatenate([free, oldest[len(free):]])
        slots = free[:k]
        self.valid[slots] = True
        self.index[slots] = index
        self.px[slots] = distance * np.cos(bearing)
        self.py[slots] = distance * np.sin(bearing)
        self.conf[slots] = confidence
        self.t[slots] = t
        self.travel[slots] = 0.0
        self.turn[slots] = 0.0

    def expire(self, t):
        """Drop what eq. 10 says is stale at time t."""
        self.valid &= ~expired(t - self.t, self.travel, self.turn, self.limits)

    def merged(self):
        """Eq. 9 over the stored observations: (landmarks, D, O, P)."""
        v = self.valid
        return merge_observations(self.index[v], self.px[v], self.py[v], self.conf[v], self.n_landmarks)
