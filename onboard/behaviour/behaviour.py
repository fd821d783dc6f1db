"""Behaviour: where the robot walks and looks, steered by the filter's estimate
(never by truth), so localization errors show up as they do on a robot.

- `go_to_point`: walk to a target pose (x, y, theta). With the paper's extended
  motion model it walks at full speed far from the target and slows
  progressively inside `slow_radius` (300 mm); without it, full speed until it
  believes it has arrived, which overshoots when odometry lags the walk.
- `WaypointFollower`: walk through a closed list of waypoints without stopping.
- `HeadScanner`: the head pans back and forth over +-pan_limit, while walking
  and while standing, so the 56.9 deg camera sweeps the landmarks.
"""

import math
from dataclasses import dataclass

from onboard.angles import wrap_angle


@dataclass(frozen=True)
class BehaviourConfig:
    max_speed: float = 0.3  # m/s
    max_turn_rate: float = 1.5  # rad/s
    turn_gain: float = 2.0  # 1/s: turn rate per rad of heading error
    extended_motion_model: bool = True
    slow_radius: float = 0.3  # m: inside it the extended model slows down
    min_speed_fraction: float = 0.1  # of max_speed, at the target (the paper: "almost 0")
    align_radius: float = 0.5  # m: inside it, turn to the target heading and strafe
    arrive_distance: float = 0.05  # m: arrived when the estimate is this close ...
    arrive_angle: float = math.radians(8.0)  # rad ... and this well aligned
    pan_limit: float = math.radians(80.0)  # rad
    pan_speed: float = math.radians(100.0)  # rad/s

    def validate(self):
        for name in ("max_speed", "max_turn_rate", "turn_gain", "slow_radius", "align_radius",
                     "arrive_distance", "arrive_angle", "pan_limit", "pan_speed"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        if not 0 < self.min_speed_fraction <= 1:
            raise ValueError("min_speed_fraction must be in (0, 1]")


def walk_speed(distance, cfg: BehaviourConfig):
    """Forward speed (m/s) at `distance` m from the target: the extended motion model
    scales it down linearly inside slow_radius, never below min_speed_fraction."""
    if not cfg.extended_motion_model:
        return cfg.max_speed
    return cfg.max_speed * min(1.0, max(cfg.min_speed_fraction, distance / cfg.slow_radius))


def go_to_point(estimate, target, cfg: BehaviourConfig):
    """Walk command towards `target` (x, y, theta) from the estimated pose (x, y, theta).

    Returns ((vx, vy, vtheta) robot frame, arrived). Far away the robot faces
    where it walks; inside align_radius it strafes and turns to the target heading."""
    x, y, th = estimate
    tx, ty, tth = target
    dx, dy = tx - x, ty - y
    dist = math.hypot(dx, dy)
    heading_error = float(wrap_angle(tth - th))
    if dist < cfg.arrive_distance and abs(heading_error) < cfg.arrive_angle:
        return (0.0, 0.0, 0.0), True
    bearing = float(wrap_angle(math.atan2(dy, dx) - th))  # of the target, body frame
    speed = 0.0 if dist < cfg.arrive_distance else walk_speed(dist, cfg)
    if dist > cfg.align_radius:
        turn = bearing  # face the way we walk
        speed *= max(0.0, math.cos(bearing))  # turn first when facing away
    else:
        turn = heading_error
    vtheta = max(-cfg.max_turn_rate, min(cfg.max_turn_rate, cfg.turn_gain * turn))
    return (speed * math.cos(bearing), speed * math.sin(bearing), vtheta), False


class WaypointFollower:
    """Walk a closed path of waypoints (x, y) without stopping at them: the next one
    becomes the target within `reached` m, and each is approached heading for the
    one after it. `command(pose)` returns the walk command for a pose (x, y, theta)."""

    def __init__(self, waypoints, cfg: BehaviourConfig, reached=0.25):
        self.waypoints, self.cfg, self.reached = list(waypoints), cfg, reached
        self.k = 0

    def command(self, pose):
        n = len(self.waypoints)
        wx, wy = self.waypoints[self.k % n]
        if math.hypot(wx - pose[0], wy - pose[1]) < self.reached:
            self.k += 1
            wx, wy = self.waypoints[self.k % n]
        nx, ny = self.waypoints[(self.k + 1) % n]
        return go_to_point(pose, (wx, wy, math.atan2(ny - wy, nx - wx)), self.cfg)[0]


class HeadScanner:
    """Triangle-wave head pan over +-pan_limit at pan_speed: `pan(t)` (rad) for time t (s)."""

    def __init__(self, cfg: BehaviourConfig):
        self.cfg = cfg

    def pan(self, t):
        c = self.cfg
        period = 4.0 * c.pan_limit / c.pan_speed
        phase = (t % period) / period  # 0..1: 0 -> +limit -> 0 -> -limit -> 0
        return c.pan_limit * (4.0 * phase if phase < 0.25 else 2.0 - 4.0 * phase if phase < 0.75 else 4.0 * phase - 4.0)


class PointsTask:
    """Visit target poses (x, y, theta) in turn, forever: the next becomes the
    target when the robot believes it has arrived at the current one."""

    def __init__(self, points, cfg: BehaviourConfig):
        self.points, self.cfg = list(points), cfg
        self.k = 0

    def command(self, pose):
        command, arrived = go_to_point(pose, self.points[self.k % len(self.points)], self.cfg)
        if arrived:
            self.k += 1
        return command


class ScanTask:
    """Stand still (the head scanner does the looking)."""

    def command(self, pose):
        return (0.0, 0.0, 0.0)


def make_task(name, field, cfg: BehaviourConfig, bounds=None, grid=None, clearance=0.2):
    """The runtime's task by name (onboard.runtime.config.TASKS): `scan` stands and scans,
    `figure-8` walks the field's figure-8, `points` visits the paper's 14 points,
    `patrol` walks back and forth along the long axis of `bounds` (default the
    field's carpet), or in an occupancy map `grid` along a route planned on its free
    space (onboard.behaviour.grid_planner). A map without a field (laser localization)
    offers scan and patrol."""
    from onboard.behaviour.waypoints import figure8_waypoints, load_points, patrol_waypoints

    if name == "scan":
        return ScanTask()
    if name == "patrol" and grid is not None:
        from onboard.behaviour.grid_planner import patrol_route

        return WaypointFollower(patrol_route(grid, clearance), cfg)
    if name == "patrol":
        return WaypointFollower(patrol_waypoints(bounds or field.carpet), cfg)
    if field is None:
        raise ValueError(f"task '{name}' needs a field (a map offers scan and patrol)")
    if name == "figure-8":
        return WaypointFollower(figure8_waypoints(field), cfg)
    if name == "points":
        return PointsTask(load_points(), cfg)
    raise ValueError(f"unknown task '{name}'")
