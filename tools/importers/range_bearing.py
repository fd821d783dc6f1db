"""Real range-bearing landmark datasets to our log records (off-board).

A dataset of this shape (UTIAS MRCLAM is one; `tools/importers/mrclam.py` reads
it) gives, for one robot:
- velocity rows (t, v, w): the forward speed (m/s) and turn rate (rad/s)
  commanded (or measured) from t until the next row;
- sightings (t, landmark, range m, bearing rad): a camera frame's rows share
  (nearly) one time, and a frame that saw nothing has no row;
- truth rows (t, x, y, theta) from motion capture, in the dataset's frame;
- the landmarks' positions in that frame.

`to_log` turns them into one log (docs/log-format.md, "An imported range-bearing
dataset"):
- the field inline: the landmarks moved so that the field's origin is the
  middle of their bounding box (the offset goes in the header), `border` m of
  carpet around them (where the robot may be);
- `odometry`: each velocity row integrated along its arc (constant v and w) up
  to the next row, cut at every camera frame's time so that a frame sees the
  motion up to it;
- `landmarks`: the rows within `FRAME_JOIN` s of a frame's first row are one
  frame. A frame that saw nothing is not in the dataset: empty `landmarks`
  records are put in every `frame_period` s (default: the median interval
  between the frames that saw something) wherever the dataset has none, so that
  the filter's estimate and its error are reported at the camera's rate through
  the stretches without sightings too, not only where landmarks were seen;
- `truth`: the motion-capture pose interpolated at each frame's time (linear,
  the heading unwrapped), just before the frame;
- the log covers the time both the velocities and the truth cover.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from onboard.angles import wrap_angle
from onboard.errors import LeggedMclError
from onboard.logs.log_format import LOG_VERSION
from tools.importers.poses import wrap

FRAME_JOIN = 0.05  # s: sighting rows this close to a frame's first row are that frame (frames come ~0.2 s apart)
TRUTH_FAR = 0.25  # s: a frame farther than this from every truth sample is counted (its truth bridges a gap)
DEFAULT_BORDER = 2.0  # m of carpet beyond the landmarks' bounding box
NOMINAL_HEIGHT = 1.0  # m: a landmark's height, used by vision only; unused with metric distances


class ImportError_(LeggedMclError):
    """A dataset that cannot be imported (one line naming the file and what is wrong)."""


@dataclass
class RangeBearingData:
    """One robot's dataset, as arrays in the dataset's own frame and clock."""

    name: str  # e.g. "MRCLAM_Dataset6 robot 1"
    landmarks: list  # [(id, x m, y m)]
    velocities: np.ndarray  # (n, 3): t s, v m/s, w rad/s
    sightings: tuple  # (t (k,), landmark ids (list of k), range (k,) m, bearing (k,) rad)
    truth: np.ndarray  # (m, 4): t s, x m, y m, theta rad
    counts: dict = field(default_factory=dict)  # the reader's own counts (rows dropped and why)


def increasing(t):
    """Mask of the times (n,) after every time before them (a clock that steps back is dropped)."""
    return np.r_[True, t[1:] > np.maximum.accumulate(t[:-1])] if len(t) else np.zeros(0, bool)


def arc(v, w, dt):
    """The odometry increment (dx, dy, dtheta) of moving at v m/s and w rad/s for dt s along a
    circular arc (a straight line when w is 0), as the motion model composes increments: at
    the mid-point heading (onboard.filter.motion_model.compose), so the arc is its chord,
    2 (v / w) sin(w dt / 2) ahead at half the turn, and no sideways part. Arrays or floats."""
    th = w * dt
    half = 0.5 * th
    small = np.abs(half) < 1e-6
    sinc = np.where(small, 1.0 - half * half / 6.0, np.sin(half) / np.where(small, 1.0, half))  # sin(h) / h
    return v * dt * sinc, np.zeros_like(sinc), th


def group_frames(t, join=FRAME_JOIN):
    """Indices where each frame starts, for sighting times `t` (sorted): a row more than
    `join` s after its frame's first row starts the next frame."""
    starts, first = [], None
    for i, ti in enumerate(t.tolist()):
        if first is None or ti - first > join:
            starts.append(i)
            first = ti
    return np.array(starts, dtype=np.intp)


def empty_frame_times(frame_t, start, end, period):
    """Times (s) of the frames that saw nothing: every `period` s after each frame (and
    after `start`) until within half a period of the next frame (or of `end`)."""
    out, marks = [], [start, *frame_t.tolist(), end]
    for a, b in zip(marks, marks[1:]):
        k = int(math.floor((b - a) / period - 0.5))
        out.extend(a + period * np.arange(1, k + 1))
    return np.array(out, dtype=float)


def interpolate_truth(truth, t):
    """The truth (x, y, theta) at times t, linear between samples (the heading unwrapped),
    and each time's distance (s) to its nearest sample."""
    ts = truth[:, 0]
    heading = np.unwrap(truth[:, 3])
    x, y, th = (np.interp(t, ts, c) for c in (truth[:, 1], truth[:, 2], heading))
    j = np.clip(np.searchsorted(ts, t), 1, len(ts) - 1)
    nearest = np.minimum(np.abs(t - ts[j - 1]), np.abs(ts[j] - t))
    return x, y, wrap_angle(th), nearest


def to_log(data, border=DEFAULT_BORDER, frame_period=None, empty_frames=True, source="range-bearing",
           imported_from=""):
    """(header, records) of one robot's dataset: see the module's docstring."""
    vel, truth = data.velocities, data.truth
    if len(vel) < 2:
        raise ImportError_(f"{data.name}: fewer than two velocity rows: no odometry to integrate")
    if len(truth) < 2:
        raise ImportError_(f"{data.name}: fewer than two truth rows")
    if not data.landmarks:
        raise ImportError_(f"{data.name}: no landmarks")
    counts = dict(data.counts)
    start, end = max(vel[0, 0], truth[0, 0]), min(vel[-1, 0], truth[-1, 0])
    if not end > start:
        raise ImportError_(f"{data.name}: the velocities ({vel[0, 0]:.3f}-{vel[-1, 0]:.3f} s) and the truth "
                           f"({truth[0, 0]:.3f}-{truth[-1, 0]:.3f} s) share no time")
    st, sid, sr, sb = data.sightings
    order = np.argsort(st, kind="stable")
    st, sr, sb = st[order], sr[order], sb[order]
    sid = [sid[i] for i in order.tolist()]
    inside = (st >= start) & (st <= end)
    counts["sightings_outside_truth_or_odometry"] = int((~inside).sum())
    keep = np.flatnonzero(inside)
    st, sr, sb, sid = st[keep], sr[keep], sb[keep], [sid[i] for i in keep.tolist()]
    starts = group_frames(st)
    frame_t = st[starts]
    if frame_period is None:
        gaps = np.diff(frame_t)
        frame_period = float(np.median(gaps)) if len(gaps) else 0.25
    if not frame_period > 0:
        raise ImportError_(f"{data.name}: the frame period must be > 0 s, got {frame_period:g}")
    empty_t = empty_frame_times(frame_t, start, end, frame_period) if empty_frames else np.zeros(0)
    # every frame in time order: (t, first sighting row, end row); an empty frame has none
    bounds = np.append(starts, len(st))
    frames = sorted([(float(frame_t[k]), int(bounds[k]), int(bounds[k + 1])) for k in range(len(starts))]
                    + [(float(t), 0, 0) for t in empty_t.tolist()])
    times = np.array([f[0] for f in frames])
    tx, ty, tth, nearest = interpolate_truth(truth, times)
    field_dict, offset = field_of(data, border)
    tx, ty = tx - offset[0], ty - offset[1]
    odometry = odometry_records(vel, times, start, end, counts)
    records, oi = [], 0
    for k, (t, a, b) in enumerate(frames):
        while oi < len(odometry) and odometry[oi]["t"] <= t:
            records.append(odometry[oi])
            oi += 1
        records.append({"type": "truth", "t": t - start, "x": float(tx[k]), "y": float(ty[k]),
                        "theta": float(tth[k])})
        records.append({"type": "landmarks", "t": t - start, "observations": [
            {"landmark": sid[i], "bearing": wrap(sb[i]), "distance": float(sr[i])} for i in range(a, b)]})
    records.extend(odometry[oi:])
    for r in odometry:
        r["t"] -= start
    counts.update(frames_with_sightings=len(starts), empty_frames=len(empty_t), observations=len(st),
                  truth_far_from_samples=int((nearest > TRUTH_FAR).sum()))
    header = {"type": "header", "t": 0.0, "version": LOG_VERSION, "source": source, "imported_from": imported_from,
              "field": field_dict, "field_offset": list(offset), "time_offset": float(start),
              "distances": "metric", "rate": 1.0 / frame_period, "import": counts}
    return header, records


def odometry_records(vel, cuts, start, end, counts):
    """`odometry` records (times on the dataset's clock) of velocity rows (n, 3) within
    [start, end]: each row along its arc to the next row, cut at the times `cuts`."""
    ahead = increasing(vel[:, 0])
    counts["clock_steps_back"] = int((~ahead).sum())  # a row not after every row before it: dropped
    t, v, w = vel[ahead, 0], vel[ahead, 1], vel[ahead, 2]
    # the segments: each row's interval [t_i, t_i+1), cut at every frame time inside one
    edges = np.unique(np.concatenate([t, cuts]))
    edges = edges[(edges >= start) & (edges <= end)]
    a, b = edges[:-1], edges[1:]
    row = np.searchsorted(t, a, side="right") - 1  # the row in force at each segment's start
    dx, dy, dth = arc(v[row], w[row], b - a)
    counts["velocity_rows"] = int(len(vel))
    counts["odometry"] = int(len(a))
    return [{"type": "odometry", "t": float(tb), "dx": float(x), "dy": float(y), "dtheta": float(th)}
            for tb, x, y, th in zip(b.tolist(), dx.tolist(), dy.tolist(), dth.tolist())]


def field_of(data, border):
    """The field inline (the log format's keys) and the offset (x, y) m: where the field's
    origin is in the dataset's frame (field = dataset - offset)."""
    xy = np.array([(x, y) for _, x, y in data.landmarks], float)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    offset = (lo + hi) / 2.0
    length, width = (max(float(v), 0.1) for v in hi - lo)
    landmarks = [{"id": lid, "kind": "beacon", "x": float(x - offset[0]), "y": float(y - offset[1]),
                  "height": NOMINAL_HEIGHT, "unique": True} for lid, x, y in data.landmarks]
    return ({"name": data.name, "length": length, "width": width, "border": float(border), "landmarks": landmarks},
            (float(offset[0]), float(offset[1])))

