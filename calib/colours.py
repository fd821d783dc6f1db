"""Learning a colour table (onboard.vision.colour_table) from labelled frames.

A labelled frame is a YCbCr frame and a label image of the same size (an
index per pixel into a list of names; a name that is not a colour class,
such as `hall`, and unlabelled pixels train nothing). For each class the
interior pixels (whose 3x3 neighbourhood carries the same label: edges are
blurred mixtures) give per-channel ranges, the 0.5th to 99.5th percentile
widened by `margin` grey levels. Classes with fewer pixels come first in
the table (they are the specific ones). `confusion` scores a table on other
labelled frames.
"""

import numpy as np

from onboard.vision.colour_table import ColourTable

NOT_COLOURS = ("hall", "unknown", "")  # label names that are not colour classes


class ColourSamplesError(ValueError):
    pass


def interior(labels):
    """(H, W) bool: pixels whose 3x3 neighbourhood has their own label."""
    p = np.pad(labels, 1, mode="edge")
    same = np.ones(labels.shape, bool)
    for dv in (0, 1, 2):
        for du in (0, 1, 2):
            same &= p[dv:dv + labels.shape[0], du:du + labels.shape[1]] == labels
    return same


def pixels_by_class(samples, names):
    """{name: (K, 3) YCbCr values} of the interior pixels of each colour class."""
    out = {}
    for frame, labels in samples:
        if frame.shape[:2] != labels.shape:
            raise ColourSamplesError(f"label image {labels.shape} does not match frame {frame.shape[:2]}")
        inner = interior(labels)
        for k, name in enumerate(names):
            if name in NOT_COLOURS:
                continue
            m = inner & (labels == k)
            if m.any():
                out.setdefault(name, []).append(frame[m])
    return {k: np.concatenate(v) for k, v in out.items()}


def learn_table(samples, names, margin=8, min_pixels=50):
    """A ColourTable from labelled frames [(frame, labels)] with label `names`."""
    px = pixels_by_class(samples, names)
    px = {k: v for k, v in px.items() if len(v) >= min_pixels}
    if not px:
        raise ColourSamplesError(f"no colour class has {min_pixels} labelled interior pixels")
    ranges = {}
    for name in sorted(px, key=lambda k: len(px[k])):  # rare, specific classes first
        lo = np.percentile(px[name], 0.5, axis=0) - margin
        hi = np.percentile(px[name], 99.5, axis=0) + margin
        ranges[name] = tuple((int(max(a, 0)), int(min(b, 255))) for a, b in zip(lo, hi))
    return ColourTable.from_ranges(ranges)


def confusion(table, samples, names):
    """Interior-pixel confusion: {true name: {predicted class name: count}}."""
    out = {}
    for frame, labels in samples:
        got = table.segment(frame)
        inner = interior(labels)
        for k, name in enumerate(names):
            m = inner & (labels == k)
            if not m.any():
                continue
            counts = np.bincount(got[m], minlength=len(table.classes))
            row = out.setdefault(name, {})
            for c, n in zip(table.classes, counts):
                if n:
                    row[c] = row.get(c, 0) + int(n)
    return out
