"""The camera model: pixels to body-frame bearings and elevations, and back.

Pinhole camera, square pixels. Image: column u to the right, row v down,
pixel centres at integer + 0.5. Camera frame: x along the optical axis, y
left, z up. Head chain (ERS-7 style): the neck joint sits `neck_x` ahead of
the body origin at `neck_height` above the ground; the head tilts (about the
body's y axis, positive nose down) then pans (about z, positive left); the
camera sits `head_length` along the head from the neck joint. The body is
taken level (its roll and pitch while walking are the camera shake vision
must live with).
"""

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    width: int = 208  # px
    height: int = 160  # px
    hfov: float = math.radians(56.9)  # rad
    vfov: float = math.radians(45.2)  # rad
    neck_x: float = 0.07  # m ahead of the body origin
    neck_height: float = 0.19  # m above the ground
    head_length: float = 0.08  # m from the neck joint to the camera

    def validate(self):
        if self.width < 8 or self.height < 8:
            raise ValueError("width and height must be >= 8 px")
        for name in ("hfov", "vfov", "neck_height"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")

    @property
    def focal(self) -> float:
        """Focal length in pixels (from the horizontal field of view)."""
        return (self.width / 2) / math.tan(self.hfov / 2)

    @property
    def centre(self):
        return self.width / 2, self.height / 2


def head_rotation(pan, tilt):
    """Rotation (3, 3) from the camera frame to the body frame: Rz(pan) Ry(tilt), tilt nose-down positive."""
    cp, sp, ct, st = math.cos(pan), math.sin(pan), math.cos(tilt), math.sin(tilt)
    rz = np.array([[cp, -sp, 0.0], [sp, cp, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[ct, 0.0, st], [0.0, 1.0, 0.0], [-st, 0.0, ct]])  # +tilt turns the axis downwards
    return rz @ ry


def camera_xyz(cam: CameraModel, pan, tilt):
    """The camera's position (x, y, z) floats in the body frame, z above the ground (m):
    the neck joint plus `head_length` along the head, Rz(pan) Ry(tilt) (1, 0, 0)."""
    ct = math.cos(tilt) * cam.head_length
    return cam.neck_x + ct * math.cos(pan), ct * math.sin(pan), cam.neck_height - cam.head_length * math.sin(tilt)


def camera_position(cam: CameraModel, pan, tilt):
    """The camera's position (3,) in the body frame, z above the ground (m)."""
    return np.array(camera_xyz(cam, pan, tilt))


def point_angles(cam: CameraModel, u, v, pan, tilt):
    """`bearing_elevation` of one image point (u, v px) as floats, without arrays (vision
    measures two points per detection: numpy's per-call cost would be most of it)."""
    cx, cy = cam.centre
    x, y, z = cam.focal, cx - u, cy - v  # the pixel's ray, camera frame
    ct, st = math.cos(tilt), math.sin(tilt)
    x, z = ct * x + st * z, ct * z - st * x  # Ry(tilt)
    return pan + math.atan2(y, x), math.atan2(z, math.hypot(x, y))  # Rz(pan) turns the bearing only


def pixel_rays(cam: CameraModel, u, v, pan, tilt):
    """Body-frame unit rays (3, K) through image points u, v (px)."""
    cx, cy = cam.centre
    f = cam.focal
    rays = np.stack([np.full(np.shape(u), f, float), cx - np.asarray(u, float), cy - np.asarray(v, float)])
    rays = head_rotation(pan, tilt) @ rays.reshape(3, -1)
    return rays / np.linalg.norm(rays, axis=0)


def bearing_elevation(cam: CameraModel, u, v, pan, tilt):
    """Body-frame bearing (rad, CCW from ahead) and elevation (rad, up) of image points."""
    r = pixel_rays(cam, u, v, pan, tilt)
    return np.arctan2(r[1], r[0]), np.arctan2(r[2], np.hypot(r[0], r[1]))


def project(cam: CameraModel, points, pan, tilt):
    """Body-frame points (3, K) to image (u, v) px and depth along the optical axis (m)."""
    rel = head_rotation(pan, tilt).T @ (np.asarray(points, float) - camera_position(cam, pan, tilt)[:, None])
    cx, cy = cam.centre
    depth = rel[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = cx - cam.focal * rel[1] / depth
        v = cy - cam.focal * rel[2] / depth
    return u, v, depth
