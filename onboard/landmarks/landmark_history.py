"""Landmark history (the paper's HST, eqs. 7-10).

Each observation with a distance is kept as a 2-D vector relative to the
robot (body frame, m) and moved by the robot's own motion every cycle, so that
landmarks seen in different frames can be triangulated together. The paper
subtracts the translation only (eqs. 7-8); we apply the full planar motion
(translation and rotation), which reduces to it when the robot does not turn.
"""

import math

import numpy as np

from onboard.angles import wrap_one


def shift_vectors(px, py, dx, dy, dtheta):
    """Eqs. 7-8: express body-frame vectors (arrays, m) in the robot's frame after it
    moved by (dx, dy, dtheta) (floats) in its old frame: pos' = R(-dtheta) (pos - (dx, dy)).
    (The odometry frame's points into the body frame, with the robot's pose for the move.)"""
    c, s = math.cos(dtheta), math.sin(dtheta)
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
    dsum = np.bincount(index, weights=conf * d, minlength=n_landmarks)
    per_m = conf / np.maximum(d, 1e-12)  # the unit vector (cos o, sin o) is (px, py) / d
    csum = np.bincount(index, weights=per_m * px, minlength=n_landmarks)
    ssum = np.bincount(index, weights=per_m * py, minlength=n_landmarks)
    psum, count = psum[seen], count[seen]
    return seen, dsum[seen] / psum, np.arctan2(ssum[seen], csum[seen]), psum / count


class LandmarkHistory:
    """Fixed-capacity store of recent landmark observations (arrays, no per-entry objects).

    Observations are kept in an odometry frame: the robot's pose in it is
    dead-reckoned from the body-frame increments (`move`: plain Python, O(1) a
    cycle), each observation is stored as the point it was seen at in that
    frame, with the distance walked and the angle turned until then. Eqs. 7-8's
    shift of every stored vector by every increment is then one shift from the
    odometry frame into the body frame when the history is read (`merged`), and
    eq. 10's travel and turn are differences of running totals. The frame is
    re-anchored at the robot whenever the history empties.
    """

    def __init__(self, limits, n_landmarks):
        self.limits = limits
        self.n_landmarks = n_landmarks
        cap = limits.capacity
        self.valid = np.zeros(cap, dtype=bool)
        self.index = np.zeros(cap, dtype=np.intp)
        self.ox = np.zeros(cap)  # m, odometry frame: where each observation's landmark was seen
        self.oy = np.zeros(cap)
        self.conf = np.zeros(cap)
        self.t = np.zeros(cap)  # s: when it was seen
        self.walked_at = np.zeros(cap)  # m: the running distance walked when it was seen
        self.turned_at = np.zeros(cap)  # rad: the running angle turned when it was seen
        self._bounds = None  # (min t, max t, min walked_at, min turned_at) of the stored ones; None: empty
        self._anchor()

    def _anchor(self):
        """Start a new odometry frame at the robot (nothing is stored)."""
        self.x = self.y = self.theta = 0.0  # the robot's pose in the odometry frame (m, m, rad)
        self.walked = self.turned = 0.0  # running distance walked (m) and angle turned (rad)

    def clear(self):
        self.valid[:] = False
        self._bounds = None
        self._anchor()

    def __len__(self):
        return int(self.valid.sum())

    def move(self, dx, dy, dtheta):
        """The robot moved by a body-frame increment (m, m, rad): its pose in the
        odometry frame, and the running distance walked and angle turned."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        self.x += c * dx - s * dy  # eqs. 7-8's convention: translate in the old frame, then turn
        self.y += s * dx + c * dy
        self.theta = wrap_one(self.theta + dtheta)
        self.walked += math.hypot(dx, dy)
        self.turned += abs(dtheta)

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
        full = len(free) < k
        if full:
            oldest = np.argsort(np.where(self.valid, self.t, -np.inf))
            free = np.concatenate([free, oldest[len(free):]])
        slots = free[:k]
        self.valid[slots] = True
        self.index[slots] = index
        heading = bearing + self.theta  # odometry frame
        self.ox[slots] = self.x + distance * np.cos(heading)
        self.oy[slots] = self.y + distance * np.sin(heading)
        self.conf[slots] = confidence
        self.t[slots] = t
        self.walked_at[slots] = self.walked
        self.turned_at[slots] = self.turned
        if full or self._bounds is None:
            self._update_bounds()
        else:
            t_min, t_max, walked_min, turned_min = self._bounds
            self._bounds = (min(t_min, t), max(t_max, t), walked_min, turned_min)

    def _update_bounds(self):
        v = self.valid
        if not v.any():
            self._bounds = None
            self._anchor()
            return
        t = self.t[v]
        self._bounds = (float(t.min()), float(t.max()), float(self.walked_at[v].min()), float(self.turned_at[v].min()))

    def expire(self, t):
        """Drop what eq. 10 says is stale at time t. Nothing to look at while even the
        oldest, farthest and most turned-from observation is fresh (eq. 10 is monotone)."""
        if self._bounds is None:
            return
        t_min, t_max, walked_min, turned_min = self._bounds
        lim = self.limits
        if (t - t_min <= lim.max_age and t - t_max >= 0 and self.walked - walked_min <= lim.max_travel
                and self.turned - turned_min <= lim.max_turn):
            return
        self.valid &= ~expired(t - self.t, self.walked - self.walked_at, self.turned - self.turned_at, lim)
        self._update_bounds()

    def merged(self):
        """Eq. 9 over the stored observations, in the body frame: (landmarks, D, O, P)."""
        v = self.valid
        px, py = shift_vectors(self.ox[v], self.oy[v], self.x, self.y, self.theta)
        return merge_observations(self.index[v], px, py, self.conf[v], self.n_landmarks)
