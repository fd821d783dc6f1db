"""`sim://?seed=N&scenario=figure-8&disturbance=kidnap&x=0&y=0&theta=0&config=sim.toml`:
the simulator as a backend, driven by the loop's walk and head commands.

Each `poll()` advances the simulated robot by one camera frame (1/rate s of
simulated time) under the latest commands and returns that frame's odometry,
joints (head pan), truth and landmarks records. The loop runs at the camera
rate, so simulated time follows the loop's clock; a fast-running test loop
simply simulates faster.

Parameters: `seed` (int, 0), `scenario` (what the robot is to do: one of the
runtime's tasks, scan, figure-8 or points; the loop's behaviour does it by its
estimate, and `--task` overrides it), `x`, `y`, `theta` (start pose, field frame, m and
rad; default the centre facing +x), `disturbance` (none, collision, kidnap or
mixed; `every` s apart, default 30; collisions hold the body `hold` s, default
5), `config` (a TOML file with a [sim] table of noise settings), `camera`
(`landmarks`: landmark observations, the default; `frames`: rendered 208x160
YCbCr frames, hal.sim.render, which the loop's vision turns into observations).
With `map=YAML` it is instead a wheeled robot with a laser scanner in that
occupancy map (hal.sim.corridor_backend).
"""

from hal.base import Backend
from hal.sim.scenarios import CAMERAS, DISTURBANCES, DisturbanceSchedule, FrameCamera, frame_records, truth_record
from hal.sim.simulator import Simulator, load_sim_config
from onboard.runtime.config import TASKS
from onboard.errors import HalError
from onboard.logs.log_format import LOG_VERSION


class SimBackend(Backend):
    simulated = True  # poll() steps the simulated world (and renders its frames)
    def __init__(self, field, seed=0, pose=(0.0, 0.0, 0.0), sim_cfg=None, disturbance="none", every=30.0, hold=5.0,
                 scenario=None, camera="landmarks"):
        self.sim = Simulator(field, sim_cfg or load_sim_config(None), seed=seed, pose=pose)
        self.schedule = DisturbanceSchedule(disturbance, every, hold)
        self.command = (0.0, 0.0, 0.0)
        self.pan = None  # None: the simulated head scans by itself until commanded
        self.header = {"type": "header", "t": 0.0, "version": LOG_VERSION, "source": "sim", "field": field.to_dict(),
                       "seed": seed, "disturbance": disturbance, "rate": self.sim.cfg.rate}
        if scenario is not None:
            self.header["scenario"] = scenario
        self.header["camera"] = camera
        self.frames = FrameCamera(field, seed) if camera == "frames" else None
        self._started = False

    @classmethod
    def from_url(cls, params, field=None, **context):
        if "map" in params.query:  # a robot with a laser scanner in an occupancy map
            from hal.sim.corridor_backend import CorridorBackend

            return CorridorBackend.from_url(params, **context)
        if field is None:
            raise HalError(f"{params.url}: the simulator needs a field")
        seed = params.get("seed", int, 0)
        scenario = params.get("scenario")
        if scenario is not None and scenario not in TASKS:
            raise HalError(f"{params.url}: unknown scenario '{scenario}' (known: {', '.join(TASKS)})")
        pose = tuple(params.get(k, float, 0.0) for k in ("x", "y", "theta"))
        disturbance = params.get("disturbance", str, "none")
        if disturbance not in DISTURBANCES:
            raise HalError(f"{params.url}: unknown disturbance '{disturbance}' (known: {', '.join(DISTURBANCES)})")
        every, hold = params.get("every", float, 30.0), params.get("hold", float, 5.0)
        if every <= 0 or hold < 0:
            raise HalError(f"{params.url}: 'every' must be > 0 and 'hold' >= 0")
        config = params.get("config")
        camera = params.get("camera", str, "landmarks")
        if camera not in CAMERAS:
            raise HalError(f"{params.url}: unknown camera '{camera}' (known: {', '.join(CAMERAS)})")
        params.done()
        return cls(field, seed, pose, load_sim_config(config), disturbance, every, hold, scenario, camera)

    def walk(self, vx, vy, vtheta):
        self.command = (float(vx), float(vy), float(vtheta))

    def head(self, pan, tilt=0.0):
        self.pan = float(pan)

    def poll(self):
        out = []
        if not self._started:  # where the robot starts, for viewers and tests
            self._started = True
            out.append(truth_record(self.sim))
        return out + frame_records(self.sim, self.command, self.schedule, self.frames, pan=self.pan, joints=True)

    def status(self):
        return {"sim_time": round(self.sim.t, 3), "disturbances": self.schedule.count}
