"""Angle helpers (radians). All functions accept scalars or numpy arrays."""

import math

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_angle(a):
    """Wrap angle(s) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % TWO_PI - np.pi


def wrap_one(a: float) -> float:
    """`wrap_angle` for one float, in plain Python math (no numpy call): [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi


def wrap_angle_fast(a):
    """Wrap angle(s) to [-pi, pi] (either end for an exact odd multiple of pi).
    Cheaper than `wrap_angle` on arrays: rounding instead of a floating modulo."""
    return a - TWO_PI * np.rint(a * (1.0 / TWO_PI))


def wrap_angle_in_place(a):
    """`wrap_angle_fast` on a float array, in place (one temporary); returns it."""
    turns = np.rint(a * (1.0 / TWO_PI))
    turns *= TWO_PI
    a -= turns
    return a


def circular_mean(angles, weights=None):
    """Weighted circular mean of `angles` (rad), in [-pi, pi].

    Weights need not be normalised; with all-zero weights the plain circular
    mean is returned.
    """
    angles = np.asarray(angles, dtype=float)
    if weights is None or not np.any(weights):
        weights = np.ones_like(angles)
    s = np.dot(weights, np.sin(angles))
    c = np.dot(weights, np.cos(angles))
    return float(np.arctan2(s, c))
