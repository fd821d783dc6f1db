"""Landmark-level simulator, as in the paper's own: no images, no physics;
the robot walks by velocity commands, its head pans, and it reports what the
localization layer sees: landmark observations and odometry.

Noise model (all in `SimConfig`, every number configurable):
- observations: landmarks inside the camera's horizontal field of view
  (56.9 deg, ERS-7) of the panning head are detected with a probability falling
  with range; bearing gets Gaussian noise; the raw distance is biased short,
  more so with range (bias(d) = bias_far * (d / bias_range)^bias_exponent,
  20 % at 5 m by default), times Gaussian relative noise; walking shakes the
  camera, so detections are lost (30 % at full speed) and bearings err more
  (3 deg more at full speed) in proportion to speed; the confidence follows
  the landmark's apparent size in pixels; a few detections are misread as
  another landmark of the same kind.
- odometry: the walk engine reports the commanded displacement; the body truly
  moves a noisy, systematically shorter (slip) and slightly curving version of
  what the legs do. The legs walk in whole steps: the command is read when a
  step begins (every `step_period` s) and that step is carried out to the end
  even if the command changes meanwhile, so a short burst of walking moves the
  body by a whole step or not at all; the body's velocity then follows the
  steps with a first-order lag (it has mass). Odometry is therefore worst
  when the command changes abruptly and at full speed near a target, the
  paper's motion-model problem that its extended motion model addresses.
Disturbances: collision (body held, odometry runs on) and kidnap (teleport).
Seeded and deterministic: one numpy Generator drives everything.
"""

import math
from dataclasses import dataclass

import numpy as np

from hal.sim.gait import TrotGait
from onboard.angles import wrap_angle
from onboard.filter.motion_model import compose
from onboard.tomlconf import from_table, read_toml


@dataclass(frozen=True)
class SimConfig:
    rate: float = 30.0  # camera frames (and odometry records) per s
    fov: float = math.radians(56.9)  # horizontal field of view, rad
    image_width: int = 208  # px, for apparent sizes
    head_pan_limit: float = math.radians(80.0)  # head scans +- this, rad
    head_pan_speed: float = math.radians(100.0)  # rad/s
    min_range: float = 0.15  # m: closer landmarks are not recognised
    max_range: float = 7.0  # m
    detect_near: float = 0.95  # detection probability at 0 m ...
    detect_far: float = 0.6  # ... falling linearly to this at max_range
    bearing_sigma: float = math.radians(2.5)  # rad
    # Walking shakes the camera (the body rolls and pitches with each step, which
    # the head's kinematic chain does not see): blur loses detections and the
    # bearing errs more. Both grow linearly with walking speed, these at full speed.
    walk_detection_loss: float = 0.3  # fraction of the detection probability lost
    walk_bearing_sigma: float = math.radians(3.0)  # rad of extra bearing noise (added in quadrature)
    distance_sigma: float = 0.06  # relative
    bias_far: float = 0.20  # fraction underestimated at bias_range
    bias_range: float = 5.0  # m
    bias_exponent: float = 1.5
    distance_dropout: float = 0.05  # probability a detection has no distance (cut by the image border)
    misread_rate: float = 0.01  # probability a detection is reported as another landmark of its kind
    confidence_pixels: float = 20.0  # apparent height (px) at which confidence reaches 1
    # Odometry: true motion = commanded * (1 - slip) + noise, curving by drift.
    slip_translation: float = 0.08
    slip_rotation: float = 0.05
    drift: float = 0.05  # rad of unreported turn per m walked
    odometry_sigma_translation: float = 0.05  # relative, per step
    odometry_sigma_rotation: float = 0.05  # relative, per step
    max_speed: float = 0.3  # m/s forward (ERS-7 walk)
    max_turn_rate: float = 1.5  # rad/s
    step_period: float = 0.25  # s: the walk reads the command once per step (0: continuously)
    walk_time_constant: float = 0.1  # s: the body's velocity follows the legs' with this lag

    def validate(self):
        for name in ("rate", "fov", "max_range", "bias_range", "confidence_pixels", "max_speed", "max_turn_rate"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        for name in ("step_period", "walk_time_constant"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        for name in ("detect_near", "detect_far", "distance_dropout", "misread_rate", "bias_far"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1]")

    def focal_pixels(self) -> float:
        return (self.image_width / 2) / math.tan(self.fov / 2)


def load_sim_config(path=None) -> SimConfig:
    """Simulator settings from a TOML file's [sim] table (defaults for the rest)."""
    if path is None:
        return SimConfig()
    return from_table(SimConfig, read_toml(path).get("sim", {}), f"{path}: [sim]")


def distance_bias(d, cfg: SimConfig):
    """Fraction by which vision underestimates a distance d (m)."""
    return cfg.bias_far * (np.asarray(d) / cfg.bias_range) ** cfg.bias_exponent


G = 9.81  # m/s^2


class Simulator:
    """The simulated robot: truth pose, head pan, clock; steps at cfg.rate."""

    def __init__(self, field, cfg=SimConfig(), seed=0, pose=(0.0, 0.0, 0.0)):
        self.field = field
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.pose = np.array(pose, dtype=float)
        self.t = 0.0
        self.pan = 0.0
        self.pan_dir = 1.0
        self.held_until = -1.0  # collision: body held while t < held_until
        self.velocity = np.zeros(3)  # the body's actual walk velocity (robot frame)
        self.step_velocity = np.zeros(3)  # the legs' velocity: the command read at the step's start
        self.next_step_t = 0.0  # when the current step ends and the command is read again
        self.kinds = [lm.kind for lm in field.landmarks]
        self.gait = None  # leg joint angles (hal.sim.gait): started by the first joints() call, so runs
        # that never read joints (experiments, landmark logs) do not pay for the trot
        self._joint_rng = np.random.default_rng([seed, 1])  # encoder noise: apart from the main stream
        self._imu_rng = np.random.default_rng([seed, 3])  # accelerometer and foot-load noise, apart too
        self.fallen_until = -1.0  # on its side while t < fallen_until
        self.lifted_until = -1.0  # in a referee's hands while t < lifted_until
        self._put_down_at = None  # where a pick-up ends

    @property
    def dt(self):
        return 1.0 / self.cfg.rate

    def step(self, vx, vy, vtheta, pan=None):
        """Advance one frame under a walk command (m/s, m/s, rad/s, robot frame) and,
        optionally, a head pan command (rad; None: the head scans by itself).
        Returns the odometry increment (dx, dy, dtheta) the walk engine reports."""
        c, dt, rng = self.cfg, self.dt, self.rng
        speed = math.hypot(vx, vy)
        if speed > c.max_speed:
            vx, vy = vx * c.max_speed / speed, vy * c.max_speed / speed
        vtheta = float(np.clip(vtheta, -c.max_turn_rate, c.max_turn_rate))
        odo = (vx * dt, vy * dt, vtheta * dt)
        self.t += dt
        self._move_head(pan)
        standing = not self.step_velocity.any()
        if standing or self.t >= self.next_step_t - 1e-9:  # a step begins (at once from standing)
            self.step_velocity = np.array([vx, vy, vtheta])
            self.next_step_t = self.t + c.step_period if c.step_period > 0 else self.t
            if self.gait is not None:
                self.gait.new_step(self.step_velocity * max(c.step_period, dt), self.step_velocity.any())
        lag = 1.0 - math.exp(-dt / c.walk_time_constant) if c.walk_time_constant > 0 else 1.0
        self.velocity += lag * (self.step_velocity - self.velocity)
        phase = 1.0 - (self.next_step_t - self.t) / c.step_period if c.step_period > 0 else 1.0
        if self.gait is not None:
            self.gait.advance(self.velocity * dt, phase)  # the legs move even when the body is held
        if self.lifted_until >= 0 and self.t >= self.lifted_until:
            self.place(self._put_down_at)  # the referee puts it down, elsewhere
            self.lifted_until, self._put_down_at = -1.0, None
        if self.t < self.held_until or self.t < self.fallen_until or self.t < self.lifted_until:
            return odo  # collision, fallen or lifted: legs move, body does not
        e = rng.standard_normal(3)
        v = self.velocity * dt
        trans = math.hypot(v[0], v[1])
        k = 1.0 - c.slip_translation
        tdx = v[0] * k * (1 + c.odometry_sigma_translation * e[0])
        tdy = v[1] * k * (1 + c.odometry_sigma_translation * e[1])
        tdt = v[2] * (1 - c.slip_rotation) * (1 + c.odometry_sigma_rotation * e[2]) + c.drift * trans
        x, y, th = compose(*self.pose, tdx, tdy, tdt)
        xmin, xmax, ymin, ymax = self.field.carpet
        self.pose = np.array([min(max(x, xmin), xmax), min(max(y, ymin), ymax), float(th)])
        return odo

    def joints(self):
        """The joint readings now: head pan and tilt, and the legs' joints (hal.sim.gait), rad."""
        if self.gait is None:
            self.gait = TrotGait()  # all four feet down at neutral: right for a robot about to read its legs
        joints = {"head_pan": float(self.pan), "head_tilt": 0.0}
        joints.update(self.gait.joints(self._joint_rng))
        joints.update(self.imu())
        return joints

    def imu(self):
        """The body's accelerometer (m/s^2, body frame: x ahead, z up) and the share of
        its weight on each foot: upright, on its side, or lifted."""
        e = self._imu_rng.standard_normal(7)
        if self.t < self.fallen_until:
            acc, loads = (0.3 * e[0], G * self._fall_side + 0.3 * e[1], 0.3 * e[2]), (0.0, 0.0, 0.0, 0.0)
        elif self.t < self.lifted_until:
            acc, loads = (1.5 * e[0], 1.5 * e[1], G + 2.0 * e[2]), (0.0, 0.0, 0.0, 0.0)  # swung about
        else:
            acc = (0.4 * e[0], 0.4 * e[1], G + 0.4 * e[2])
            loads = tuple(min(max(0.25 + 0.08 * v, 0.0), 1.0) for v in e[3:])
        out = {f"acc_{a}": round(float(v), 4) for a, v in zip("xyz", acc)}
        out.update({f"load_{leg}": round(float(v), 4) for leg, v in zip(("lf", "rf", "lh", "rh"), loads)})
        return out

    def _move_head(self, target):
        c = self.cfg
        if target is not None:  # commanded: move towards it at the head's speed
            target = min(max(target, -c.head_pan_limit), c.head_pan_limit)
            step = c.head_pan_speed * self.dt
            self.pan += min(max(target - self.pan, -step), step)
            return
        self.pan += self.pan_dir * c.head_pan_speed * self.dt
        if abs(self.pan) > c.head_pan_limit:
            self.pan = math.copysign(2 * c.head_pan_limit - abs(self.pan), self.pan)
            self.pan_dir = -self.pan_dir

    def observe(self):
        """This frame's landmark observations: list of dicts as in the log format."""
        c, rng, f = self.cfg, self.rng, self.field
        x, y, th = self.pose
        dx, dy = f.xy[:, 0] - x, f.xy[:, 1] - y
        dist = np.hypot(dx, dy)
        bearing = wrap_angle(np.arctan2(dy, dx) - th)
        in_view = (np.abs(wrap_angle(bearing - self.pan)) < c.fov / 2) & (dist > c.min_range) & (dist < c.max_range)
        p_detect = c.detect_near + (c.detect_far - c.detect_near) * np.clip(dist / c.max_range, 0, 1)
        walking = min(1.0, math.hypot(self.velocity[0], self.velocity[1]) / c.max_speed)  # 0 standing .. 1 full speed
        p_detect = p_detect * (1.0 - c.walk_detection_loss * walking)
        bearing_sigma = math.hypot(c.bearing_sigma, c.walk_bearing_sigma * walking)
        u = rng.random((4, len(dist)))
        seen = np.flatnonzero(in_view & (u[0] < p_detect))
        if self.t < self.lifted_until:
            return []  # looking at the referee, not the field
        fallen = self.t < self.fallen_until
        out = []
        for i in seen:
            d_true = dist[i]
            b = float(wrap_angle(bearing[i] + bearing_sigma * rng.standard_normal()))
            if fallen:  # the camera lies on its side: what it sees is not where the head points
                b = float(rng.uniform(-c.fov / 2, c.fov / 2) + self.pan)
            d_raw = d_true * (1.0 - distance_bias(d_true, c)) * (1.0 + c.distance_sigma * rng.standard_normal())
            pixels = c.focal_pixels() * f.landmarks[i].height / d_true
            conf = float(min(1.0, pixels / c.confidence_pixels))
            lid = f.landmarks[i].id
            if u[1, i] < c.misread_rate:
                same = [lm.id for lm in f.landmarks if lm.kind == self.kinds[i] and lm.id != lid]
                if same:
                    lid = same[int(u[3, i] * len(same)) % len(same)]
            out.append({
                "landmark": lid,
                "bearing": round(b, 6),
                "distance": None if u[2, i] < c.distance_dropout else round(max(d_raw, 0.01), 6),
                "confidence": round(conf, 4),
            })
        return out

    # -- disturbances ------------------------------------------------------------
    def collide(self, seconds):
        """Hold the body for `seconds` while odometry keeps reporting the commands."""
        self.held_until = self.t + seconds

    def fall(self, seconds):
        """Fall on one side for `seconds`, then get up facing up to 0.5 rad off."""
        self.fallen_until = self.t + seconds
        self._fall_side = 1.0 if self.rng.random() < 0.5 else -1.0
        x, y, th = self.pose
        self.place((x, y, float(wrap_angle(th + self.rng.uniform(-0.5, 0.5)))))

    def pickup(self, seconds):
        """Lifted for `seconds`, then put down at a random spot (a referee's penalty)."""
        self.lifted_until = self.t + seconds
        self._put_down_at = self._random_spot()

    def kidnap(self):
        """Teleport to a random spot on the field with a random heading."""
        self.place(self._random_spot())

    def _random_spot(self):
        """A pose uniform over the field 0.3 m inside its lines, any heading."""
        hx, hy = self.field.length / 2 - 0.3, self.field.width / 2 - 0.3
        u = self.rng.random(3)
        return (hx * (2 * u[0] - 1), hy * (2 * u[1] - 1), math.pi * (2 * u[2] - 1))

    def place(self, pose):
        """Pick the robot up and put it down at `pose` (x, y, theta), standing still."""
        self.pose = np.array(pose, dtype=float)
        self.velocity[:] = 0.0
        self.step_velocity[:] = 0.0
