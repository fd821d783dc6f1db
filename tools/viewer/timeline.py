"""A log replayed through its filter into what viewers, plots and exports show:
per camera frame (or scan) the estimate with its covariance ellipse, a
subsample of the particles, the observations, the truth, the particle count
and the filter's time; the loop's own `stats` records; and the world (the
field, or the occupancy map and its markers).

The filter runs with the settings the log's header records (a runtime
recording carries its config, calibration and seed), so the estimates are the
ones the robot had; a log without them gets the defaults.
"""

import base64
import math
import time
from dataclasses import dataclass, field

import numpy as np

from onboard.runtime.driver import replay
from onboard.runtime.settings import build_driver, settings_from_header, with_overrides
from onboard.logs.log_format import LogReader
from onboard.runtime.telemetry import as_number

PARTICLES_SHOWN = 200  # per frame: an evenly strided subsample


@dataclass
class Timeline:
    world: dict  # world_of_field or world_of_map
    frames: list = field(default_factory=list)  # frame dicts, in time order
    stats: list = field(default_factory=list)  # (t, stats map) from the log's `stats` records
    warning: str | None = None  # what of the log was damaged (skipped, or cut), if anything
    settings: object = None  # the RunSettings the log was replayed with


def ellipse(cov, k=2.0):
    """The k-sigma ellipse of a 2x2 position covariance: (semi-axis a, semi-axis b,
    angle of a from the x axis) in m, m, rad."""
    vals, vecs = np.linalg.eigh(np.asarray(cov)[:2, :2])
    vals = np.maximum(vals, 0.0)
    return k * math.sqrt(vals[1]), k * math.sqrt(vals[0]), math.atan2(vecs[1, 1], vecs[0, 1])


def world_of_field(f):
    """The field for drawing: its carpet, lines and landmarks."""
    return {"kind": "field", "name": f.name, "length": f.length, "width": f.width, "carpet": list(f.carpet),
            "landmarks": [{"id": lm.id, "kind": lm.kind, "x": lm.x, "y": lm.y, "unique": lm.unique}
                          for lm in f.landmarks]}


def world_of_map(grid, path):
    """The occupancy map for drawing: cells row by row from the bottom (0 free,
    1 obstacle, 2 unknown) as base64 bytes, and the markers."""
    cells = np.where(grid.obstacle, 1, 0).astype(np.uint8)
    if grid.known_free is not None:
        cells[~grid.obstacle & ~grid.known_free] = 2
    h, w = cells.shape
    x0, y0 = grid.origin
    return {"kind": "map", "name": str(path), "width": w, "height": h, "resolution": grid.resolution,
            "origin": [x0, y0], "bounds": [x0, x0 + w * grid.resolution, y0, y0 + h * grid.resolution],
            "cells": base64.b64encode(cells.tobytes()).decode("ascii"), "markers": grid.markers.tolist()}


def world_of_settings(settings):
    """The world a run's settings name: its field, or its occupancy map."""
    if settings.kind == "laser":
        from onboard.laser.occupancy_map import load_map

        return world_of_map(load_map(settings.map), settings.map)
    return world_of_field(settings.field)


def world_of_static(static, map_path=None):
    """(the world a robot's `static` telemetry describes, or None; the map path it named
    that was not opened, or None). Its inline field; or a map: the robot names its map,
    but only a map shipped with legged-mcl or the one given (`map_path`) is opened, never
    a path from the network (it could name /dev/zero, a FIFO, or a file the user would
    not show)."""
    from onboard.errors import LeggedMclError
    from onboard.landmarks.field import field_from_dict

    try:
        if isinstance(static.get("field"), dict):
            return world_of_field(field_from_dict(static["field"])), None
        named = static.get("map")
        if map_path or _shipped_map(named):
            from onboard.laser.occupancy_map import load_map

            path = map_path or named
            return world_of_map(load_map(path), path), None
        if named is not None:
            return None, str(named)[:200]
    except LeggedMclError:
        pass
    return None, None


def _shipped_map(named):
    """Whether a map name from the network is one shipped with legged-mcl (by name, or
    a path into the package's maps; the name is looked at, never opened)."""
    from pathlib import Path

    from onboard.resources import shipped_names, shipped_path

    if not isinstance(named, str) or "\x00" in named or len(named) > 4096:
        return False
    if named in shipped_names("maps"):
        return True
    return Path(named).resolve().parent == Path(str(shipped_path("maps", "x.yaml"))).resolve().parent


def frame_of(t, estimate, pf, truth, observations, filter_ms):
    """One frame's drawable state (plain numbers and lists)."""
    n = pf.n
    idx = np.linspace(0, n - 1, min(PARTICLES_SHOWN, n)).astype(int)
    a, b, angle = ellipse(estimate.cov)
    obs = []
    for o in observations or ():
        if not isinstance(o, dict):
            continue
        obs.append({"landmark": o.get("landmark"), "bearing": as_number(o.get("bearing")),
                    "distance": as_number(o.get("distance"), None)})
    return {"t": float(t), "x": estimate.x, "y": estimate.y, "theta": estimate.theta,
            "confidence": estimate.confidence, "ellipse": [a, b, angle], "n": int(n),
            "particles": {"x": np.round(pf.pose[0, idx], 4).tolist(), "y": np.round(pf.pose[1, idx], 4).tolist(),
                          "theta": np.round(pf.pose[2, idx], 4).tolist()},
            "truth": list(truth) if truth is not None else None, "observations": obs,
            "error": math.hypot(estimate.x - truth[0], estimate.y - truth[1]) if truth is not None else None,
            "filter_ms": filter_ms}


def log_timeline(path, map_path=None, seed=None):
    """Replay the log at `path` into a Timeline, with the settings its header records
    (the robot's own estimates). Every complete valid record is used; `warning`
    says what was damaged (onboard.logs.log_format.LogReader)."""
    records = LogReader(path)
    header = records.header
    settings = with_overrides(settings_from_header(header, where=f"{path}: header"), seed=seed, map=map_path)
    driver = build_driver(settings)
    timeline = Timeline(world_of_settings(settings), settings=settings)
    pending_ms, before = 0.0, time.perf_counter()
    for rec, step in replay(driver, records):
        pending_ms += 1e3 * (time.perf_counter() - before)  # the filter's time on the records since the last frame
        if rec["type"] == "stats" and isinstance(rec.get("stats"), dict):
            timeline.stats.append((rec["t"], rec["stats"]))
        if step is not None:
            _append(timeline, settings, driver, step, pending_ms)
            pending_ms = 0.0
        before = time.perf_counter()
    timeline.warning = records.warning
    return timeline


SCAN_POINTS = 90  # beams of a scan drawn as endpoints


def scan_view(rec, model):
    """A scan for drawing: the markers seen as observations (bearing, distance) and
    an evenly strided set of endpoints (`scan`: bearing and range lists)."""
    from onboard.laser.scan_localizer import scan_arrays
    from onboard.laser.scan_model import select_beams, subsample

    angles, ranges, reflector = scan_arrays(rec)
    beams = select_beams(angles, ranges, reflector, model)
    seen = zip(beams.angles[beams.marker], beams.ranges[beams.marker])
    keep = subsample(len(ranges), SCAN_POINTS)
    keep = keep[np.isfinite(ranges[keep]) & (ranges[keep] > 0)]
    return ([{"landmark": "marker", "bearing": float(b), "distance": float(r)} for b, r in seen],
            {"bearing": np.round(angles[keep], 4).tolist(), "range": np.round(ranges[keep], 3).tolist()})


def _append(timeline, settings, driver, step, filter_ms):
    scan = None
    if settings.kind == "laser":
        observations, scan = scan_view(step.record, settings.robot.scan.model)
    else:
        observations = step.observations
    frame = frame_of(step.t, step.estimate, driver.loc.pf, step.truth, observations, round(filter_ms, 4))
    frame["scan"] = scan
    timeline.frames.append(frame)
