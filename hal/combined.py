"""Two backends as one: the joints (odometry, joint angles, commands) from one,
camera frames or observations from another (`--hal serial://... --camera v4l2://...`).
A poll returns the joint backend's records, then the camera's (one failing
does not lose the other's: its exception is counted in `camera_errors` or
`joint_errors`); commands go to the joint backend; status merges both."""

from hal.base import Backend


class CombinedBackend(Backend):
    def __init__(self, joints, camera):
        self.joints, self.camera = joints, camera
        self.header = dict(camera.header, **joints.header)
        self.joint_errors = self.camera_errors = 0

    @property
    def replays_a_log(self):
        return self.joints.replays_a_log or self.camera.replays_a_log

    @property
    def simulated(self):
        return self.joints.simulated and self.camera.simulated

    @property
    def validated(self):
        return self.joints.validated and self.camera.validated

    @property
    def finished(self):
        return self.joints.finished or self.camera.finished

    @property
    def warning(self):
        return self.joints.warning or self.camera.warning

    def poll(self):
        out = []
        try:
            out += self.joints.poll()
        except Exception:  # a device fault in one backend: counted, the other's records kept
            self.joint_errors += 1
        try:
            out += self.camera.poll()
        except Exception:
            self.camera_errors += 1
        return out

    def walk(self, vx, vy, vtheta):
        self.joints.walk(vx, vy, vtheta)

    def head(self, pan, tilt=0.0):
        self.joints.head(pan, tilt)

    def status(self):
        return {**self.camera.status(), **self.joints.status(), "joint_errors": self.joint_errors,
                "camera_errors": self.camera_errors}

    def close(self):
        self.joints.close()
        self.camera.close()
