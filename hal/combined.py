"""Two backends as one: the joints (odometry, joint angles, commands) from one,
camera frames or observations from another (`--hal serial://... --camera v4l2://...`).
A poll returns the joint backend's records, then the camera's; commands go to
the joint backend; status merges both."""

from hal.base import Backend


class CombinedBackend(Backend):
    def __init__(self, joints, camera):
        self.joints, self.camera = joints, camera
        self.header = dict(camera.header, **joints.header)

    @property
    def replays_a_log(self):
        return self.joints.replays_a_log or self.camera.replays_a_log

    @property
    def finished(self):
        return self.joints.finished or self.camera.finished

    @property
    def warning(self):
        return self.joints.warning or self.camera.warning

    def poll(self):
        return self.joints.poll() + self.camera.poll()

    def walk(self, vx, vy, vtheta):
        self.joints.walk(vx, vy, vtheta)

    def head(self, pan, tilt=0.0):
        self.joints.head(pan, tilt)

    def status(self):
        return {**self.camera.status(), **self.joints.status()}

    def close(self):
        self.joints.close()
        self.camera.close()
