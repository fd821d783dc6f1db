"""A joint-controller emulator on a pseudo-terminal, driven by the simulator.

It speaks docs/serial-protocol.md on the master side of an `os.openpty()`
pair; the host opens the slave (`path`) with pyserial exactly as it would a
USB serial adapter, so the real serial path is tested end to end. Each frame
(`rate` Hz) it takes the latest walk and head commands the host sent, steps
the simulated robot, and sends odometry, joint state (head pan/tilt), the
landmark observations of that camera frame, ground truth and a heartbeat.

For tests: `corrupt` (probability a sent frame has one payload byte altered
after its CRC was computed: the host must count it), `inject("bit-flip")` /
`inject("byte-drop")` (the next frame sent has one bit flipped anywhere, or
1-5 bytes missing: the link's own noise, below the framing), `yank()` / `restore()`
(the link disappears and comes back on a new pty; `link` names a symlink that
follows it, as udev's by-id links do for a re-plugged adapter), `flood(seconds)`
(for that long every frame comes with FLOOD_COPIES more valid copies of its
observations and zero-motion odometry: a controller gone wrong).

`legged-mcl fake-controller` runs one until Ctrl-C and prints the device path.
`--pose X,Y,THETA` puts the robot there at the start (m, m, rad, field frame), and
its console (standard input) moves it while it runs, for rehearsing the calibration
procedures (docs/calibration.md) as they are done on a real robot: a person places
it, a tape measures it.

  pose X Y THETA           pick it up and put it down there (m, m, rad)
  face LANDMARK D [B]      put it D m from LANDMARK, facing it (B: with the landmark
                           B degrees to the left of straight ahead; default 0)
  mark                     remember where it is now (a mark on the floor)
  where                    where it is, and since the mark: how far ahead along the
                           mark's heading, how far to its left, how far it turned
                           (what a tape and a protractor would say)
  help                     these commands
"""

import math
import os
import signal
import sys
import threading
import time
import tty

from hal.devices import serial_protocol as sp
from onboard.angles import wrap_one
from tools.importers.poses import relative
from hal.sim.scenarios import truth_record
from hal.sim.simulator import Simulator, load_sim_config
from onboard.landmarks.field import load_field



FLOOD_COPIES = 30  # extra valid frames of each kind per frame while flooding


class FakeController:
    def __init__(self, field, seed=0, sim_cfg=None, pose=(0.0, 0.0, 0.0), rate=None, corrupt=0.0, link=None,
                 send_truth=True):
        self.sim = Simulator(field, sim_cfg or load_sim_config(None), seed=seed, pose=pose)
        self.rate = rate or self.sim.cfg.rate
        self.corrupt = corrupt
        self.link = link
        self.send_truth = send_truth
        self.rng = self.sim.rng  # one seeded generator: a run is reproducible
        self.reader = sp.FrameReader()
        self.seq = 0
        self.command = (0.0, 0.0, 0.0)
        self.pan = None
        self.sent = self.corrupted = self.dropped = self.commands = 0
        self.byte_faults = []  # pending link faults for the next frames sent
        self.flood_until = -1.0  # sim time until which every frame is flooded
        self.master = self.slave = None
        self.path = None
        self._stop = threading.Event()
        self._thread = None
        self._lock = threading.Lock()
        self._open_pty()

    # -- the pseudo-terminal -----------------------------------------------------
    def _open_pty(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no line discipline: bytes pass as they are
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        if self.link:
            tmp = f"{self.link}.tmp"
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.path, tmp)
            os.replace(tmp, self.link)

    def _close_pty(self):
        for fd in (self.master, self.slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self.slave = None

    @property
    def device(self):
        """What the host should open: the link when there is one, else the pty."""
        return self.link or self.path

    def yank(self):
        """The cable is pulled: the pty goes away (the host's reads fail)."""
        with self._lock:
            self._close_pty()
            if self.link and os.path.lexists(self.link):
                os.unlink(self.link)

    def restore(self):
        """Plugged back in: a new pty (the link, if any, points at it)."""
        with self._lock:
            self._open_pty()
            self.reader.resync()

    # -- one frame -------------------------------------------------------------------
    def step(self):
        """Read the host's commands, advance the simulated robot one frame, send its data."""
        with self._lock:
            if self.master is None:
                self.sim.step(*self.command, pan=self.pan)  # the robot walks on while unplugged
                return
            self._read_commands()
            sim = self.sim
            dx, dy, dth = sim.step(*self.command, pan=self.pan)
            t = round(sim.t, 6)
            self._send(sp.ODOMETRY, {"t": t, "dx": dx, "dy": dy, "dtheta": dth})
            self._send(sp.JOINT_STATE, {"t": t, "joints": sim.joints()})
            observations = sim.observe()
            self._send(sp.OBSERVATIONS, {"t": t, "observations": observations})
            if sim.t < self.flood_until:
                for _ in range(FLOOD_COPIES):
                    self._send(sp.ODOMETRY, {"t": t, "dx": 0.0, "dy": 0.0, "dtheta": 0.0})
                    self._send(sp.OBSERVATIONS, {"t": t, "observations": observations})
            if self.send_truth:
                truth = truth_record(sim)
                del truth["type"]
                self._send(sp.TRUTH, truth)
            self._send(sp.HEARTBEAT, {"t": t})

    def _read_commands(self):
        while True:
            try:
                chunk = os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                return
            if not chunk:
                return
            for msg_type, _, p in self.reader.feed(chunk):
                try:
                    if msg_type == sp.WALK_COMMAND:
                        self.command = (float(p["vx"]), float(p["vy"]), float(p["vtheta"]))
                    elif msg_type == sp.HEAD_COMMAND:
                        self.pan = float(p["pan"])
                    else:
                        continue
                    self.commands += 1
                except (KeyError, TypeError, ValueError):
                    continue  # a malformed command is ignored, as firmware would

    def _send(self, msg_type, payload):
        frame = sp.encode_frame(msg_type, self.seq, payload)
        self.seq = (self.seq + 1) & 0xFF
        if self.corrupt and self.rng.random() < self.corrupt:
            frame = self._corrupted(frame)
            self.corrupted += 1
        if self.byte_faults:
            frame = self._link_fault(frame, self.byte_faults.pop(0))
            self.corrupted += 1
        try:
            n = os.write(self.master, frame)
        except (BlockingIOError, OSError):
            n = 0
        if n < len(frame):
            self.dropped += 1  # no one reading: the pty buffer is full
        self.sent += 1

    def _corrupted(self, frame):
        """The same frame with one payload byte changed after the CRC was computed."""
        body = bytearray(sp.cobs_decode(frame[:-1]))
        k = 2 + int(self.rng.integers(len(body) - 4))  # a payload byte (not type, sequence or CRC)
        body[k] ^= 1 + int(self.rng.integers(255))
        return sp.cobs_encode(bytes(body)) + sp.DELIMITER

    def inject(self, kind):
        """Queue a link fault for the next frame: "bit-flip" or "byte-drop"."""
        if kind not in ("bit-flip", "byte-drop"):
            raise ValueError(f"unknown link fault '{kind}'")
        with self._lock:
            self.byte_faults.append(kind)

    def flood(self, seconds):
        """Valid frames far faster than the protocol's rate, for `seconds` of simulated time."""
        with self._lock:
            self.flood_until = self.sim.t + seconds

    def _link_fault(self, frame, kind):
        b = bytearray(frame)
        if kind == "bit-flip":
            k = int(self.rng.integers(len(b)))
            b[k] ^= 1 << int(self.rng.integers(8))
        else:
            k = int(self.rng.integers(len(b)))
            del b[k:k + 1 + int(self.rng.integers(5))]
        return bytes(b)

    # -- moving it by hand ------------------------------------------------------------
    def place(self, pose):
        """Pick the robot up and put it down at `pose` (x, y, theta: m, m, rad), standing still."""
        with self._lock:
            self.sim.place(pose)

    @property
    def pose(self):
        """The robot's true pose (x, y, theta: m, m, rad)."""
        with self._lock:
            x, y, th = self.sim.pose
        return float(x), float(y), float(th)

    # -- running ---------------------------------------------------------------------
    def start(self):
        """Run in a background thread at `rate` frames per second of wall time."""
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="fake-controller", daemon=True)
        self._thread.start()
        return self

    def _run(self):
        period = 1.0 / self.rate
        next_t = time.monotonic()
        while not self._stop.is_set():
            self.step()
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with self._lock:
            self._close_pty()
        if self.link and os.path.lexists(self.link):
            os.unlink(self.link)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def parse_pose(text, what="--pose"):
    """"X,Y,THETA" (m, m, rad) -> a tuple; ValueError naming `what` otherwise."""
    try:
        pose = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        pose = ()
    if len(pose) != 3 or not all(map(math.isfinite, pose)):
        raise ValueError(f"{what} must be X,Y,THETA (m, m, rad), got {text!r}")
    return pose


def facing(field, landmark, distance, bearing_deg=0.0):
    """The pose `distance` m from `landmark` (an id on `field`) with it `bearing_deg`
    degrees left of straight ahead; ValueError when the landmark is unknown."""
    i = field.index.get(landmark)
    if i is None:
        raise ValueError(f"unknown landmark {landmark!r} (known: {', '.join(map(str, field.index))})")
    lm = field.landmarks[i]
    # from the landmark back towards the field's centre, so the robot stands on the carpet
    away = math.atan2(-lm.y, -lm.x) if (lm.x, lm.y) != (0.0, 0.0) else 0.0
    x, y = lm.x + distance * math.cos(away), lm.y + distance * math.sin(away)
    return x, y, wrap_one(math.atan2(lm.y - y, lm.x - x) - math.radians(bearing_deg))


def console_command(fake, field, line, state):
    """One console line -> the reply to print (state: {"mark": pose})."""
    words = line.split()
    if not words:
        return ""
    cmd, rest = words[0].lower(), words[1:]
    try:
        if cmd == "pose":
            fake.place(parse_pose(" ".join(rest), "pose"))
        elif cmd == "face":
            if len(rest) not in (2, 3):
                raise ValueError("face LANDMARK DISTANCE [BEARING_DEG]")
            d, b = float(rest[1]), float(rest[2]) if len(rest) == 3 else 0.0
            if not (0.0 < d < 20.0 and math.isfinite(b)):
                raise ValueError(f"distance must be in (0, 20) m, got {rest[1]}")
            fake.place(facing(field, rest[0], d, b))
        elif cmd == "mark":
            state["mark"] = fake.pose
        elif cmd == "where":
            pass
        elif cmd in ("help", "?"):
            return __doc__.split("rehearsing", 1)[1].split("\n\n", 1)[1].rstrip()
        else:
            return f"unknown command {cmd!r} (pose, face, mark, where, help)"
    except ValueError as e:
        return f"not done: {e}"
    x, y, th = fake.pose
    out = f"at x {x:+.3f} m, y {y:+.3f} m, heading {math.degrees(th):+.1f} deg"
    if "mark" in state:
        ahead, left, turned = relative(state["mark"], (x, y, th))  # along the mark's heading, to its left
        out += f"; since the mark: {ahead:+.3f} m ahead, {left:+.3f} m left, turned {math.degrees(turned):+.1f} deg"
    return out


def _console(fake, field, done):
    """Read console commands from standard input until it ends (the controller runs on)."""
    state = {}
    for line in sys.stdin:
        reply = console_command(fake, field, line, state)
        if reply:
            print(reply, flush=True)
        if done.is_set():
            return


def add_arguments(p):
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pose", metavar="X,Y,THETA", help="where the robot starts (m, m, rad; default the field's centre, "
                   "facing +x; a negative X as --pose=-1,0,0); then move it by typing commands (help)")
    p.add_argument("--field", default="paper", help="field name or TOML")
    p.add_argument("--sim-config", metavar="TOML", help="simulator noise settings ([sim] table)")
    p.add_argument("--link", metavar="PATH", help="also make PATH a symlink to the device")
    p.add_argument("--corrupt", type=float, default=0.0, help="probability a frame is corrupted (testing)")


def run(args):
    from onboard.errors import LeggedMclError

    if not 0 <= args.corrupt <= 1:
        raise LeggedMclError(f"--corrupt must be in [0, 1], got {args.corrupt}")
    try:
        pose = parse_pose(args.pose) if args.pose else (0.0, 0.0, 0.0)
    except ValueError as e:
        raise LeggedMclError(str(e)) from None
    field = load_field(args.field)
    fake = FakeController(field, seed=args.seed, sim_cfg=load_sim_config(args.sim_config), pose=pose,
                          corrupt=args.corrupt, link=args.link)
    print(f"fake controller on {fake.device}: try  legged-mcl run --hal serial://{fake.device}", flush=True)
    print("move the robot by typing here: pose X Y THETA, face LANDMARK D, mark, where, help", flush=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())  # a clean stop (the link removed) on SIGTERM too
    threading.Thread(target=_console, args=(fake, field, done), name="console", daemon=True).start()
    with fake:
        try:
            while not done.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
    print(f"sent {fake.sent} frames, received {fake.commands} commands")
    return 0
