"""Telemetry over a ZMQ XPUB socket (schema: docs/telemetry.md).

Each message is [topic, msgpack payload] (`two-part`, the default), the time
inside the payload as `t` (s), or with `three-part` framing [topic, payload,
timestamp], the timestamp ASCII seconds ("12.345678"). Both are framings
PlotJuggler's ZMQ subscriber reads (3.10.0 on; three-part only where its
receive-buffer bug is fixed, docs/telemetry.md), so payloads are maps of numbers
and lists of numbers. A subscription to every topic ("") takes every topic but
the OPT_IN ones (the thumbnail: one number per pixel would flood a plotter),
which a subscriber asks for by name.
Sending never waits: a small send high-water mark, non-blocking sends, and a
message that cannot be queued is dropped and counted. No subscriber, a slow
one or a vanished one therefore cannot delay the loop. Linger 0: closing
never waits for unsent messages.

Whoever can reach the port is assumed hostile (docs/reliability.md):
- the bind address is the config's (`[runtime] telemetry`, default the
  loopback interface only);
- subscriptions are the application's (XPUB_MANUAL): `serve()`, once per
  cycle, reads at most SUBSCRIPTIONS_PER_CYCLE of them and takes only those
  that are a prefix of a known topic, so no peer can grow the socket's
  subscription trie; a message longer than MAX_MESSAGE_IN bytes drops that peer;
- more than that in one cycle is a flood: the socket is bound afresh and the
  flooding address refused for a while (see Telemetry);
- a ZAP handler in this socket's own context admits at most `max_subscribers`
  connections at once, and with CURVE keys only the listed clients; a peer
  that never completes the handshake is dropped after HANDSHAKE_SECONDS, a
  silent one after the heartbeat timeout, so idle connections cannot use up
  the process's file descriptors.
"""

import struct
import time

import msgpack
import numpy as np
import zmq
from zmq.utils import z85

from onboard.errors import ConfigError
from onboard.safe_msgpack import unpack

def monitor_event(sock):
    """The event of one message on a zmq monitor socket, read without blocking (zmq.Again
    when none): its first frame is a 16-bit event and a 32-bit value (zmq_socket_monitor(3)).
    (Not zmq.utils.monitor: it imports asyncio, and asyncio OpenSSL, 4 MB resident.)"""
    frames = sock.recv_multipart(zmq.NOBLOCK)
    return struct.unpack("=Hi", frames[0])[0] if len(frames) == 2 and len(frames[0]) == 6 else None


SCHEMA_VERSION = 1
TOPICS = ("pose", "particles", "observations", "scan", "stats", "static", "truth", "thumbnail", "error")
OPT_IN = ("thumbnail",)  # not sent to a subscription to every topic: asked for by name
_EVERY_TOPIC = tuple(t.encode() for t in TOPICS if t not in OPT_IN)  # what "" subscribes a peer to
FRAMINGS = ("two-part", "three-part")
MAX_MESSAGE_IN = 512  # bytes a peer may send in one message: the longest topic is 12, a CURVE handshake's ~300
SUBSCRIPTIONS_PER_CYCLE = 64  # more in one cycle is a flood: an honest subscriber sends a handful, once
AUTH_PER_CYCLE = 16  # connection requests answered per serve()
HANDSHAKE_SECONDS = 2.0
HEARTBEAT_SECONDS, HEARTBEAT_TIMEOUT = 2.0, 6.0
BAN_SECONDS = 30.0  # a flooding peer's address is refused this long (doubling while it goes on)
MAX_BANNED, BAN_MEMORY = 1024, 600.0  # addresses remembered; for how long after a ban ends (s), beyond that many
_PREFIXES = frozenset(t[:k].encode() for t in TOPICS for k in range(len(t) + 1))  # what a subscription may be


class Telemetry:
    """`endpoint` a ZMQ bind address; `curve` None, or (public key, secret key, the
    set of client public keys admitted), z85, as onboard.runtime.keys loads them.

    A subscription flood cannot be refused message by message: libzmq's XPUB moves
    every subscription that has arrived into an unbounded queue whenever the
    socket is touched. So more than SUBSCRIPTIONS_PER_CYCLE in one cycle closes
    the socket (dropping that queue and every connection) and binds it again,
    and the addresses that sent most of them (libzmq tags each message with its
    sender's address) are refused for `ban_seconds` (doubling for an address
    banned again). Honest subscribers reconnect by themselves within ZMQ's
    reconnect interval."""

    def __init__(self, endpoint, hwm=16, max_subscribers=8, curve=None, ban_seconds=BAN_SECONDS, clock=time.monotonic,
                 framing="two-part"):
        if framing not in FRAMINGS:
            raise ConfigError(f"telemetry framing must be one of {', '.join(FRAMINGS)}, got {framing!r}")
        self._three_part = framing == "three-part"
        self._ctx = zmq.Context()  # its own: a context has one ZAP handler, and this one is telemetry's
        self.max_subscribers, self._curve, self._hwm = max_subscribers, curve, hwm
        self.ban_seconds, self._clock = ban_seconds, clock
        self.socket = self._monitor = None
        self._zap = self._ctx.socket(zmq.REP)
        self._zap.setsockopt(zmq.LINGER, 0)
        self._zap.bind("inproc://zeromq.zap.01")
        try:
            self.endpoint = self._open(endpoint)
        except zmq.ZMQError as e:
            self.close()
            raise ConfigError(f"telemetry {endpoint}: cannot bind: {e}") from None
        self.sent = self.dropped = 0
        self.connections = 0  # open TCP connections, in any state
        self.refused_connections = self.refused_subscriptions = self.floods = 0
        self._banned = {}  # address -> (until, seconds)
        self._packer = msgpack.Packer(use_bin_type=True)

    def _open(self, endpoint, bind=True):
        """A new XPUB socket, bound unless not asked; returns the endpoint it got (the real port of ':*')."""
        sock = self._ctx.socket(zmq.XPUB)
        for opt, value in ((zmq.SNDHWM, self._hwm), (zmq.RCVHWM, 16), (zmq.LINGER, 0), (zmq.XPUB_MANUAL, 1),
                           (zmq.MAXMSGSIZE, MAX_MESSAGE_IN), (zmq.HANDSHAKE_IVL, int(HANDSHAKE_SECONDS * 1000)),
                           (zmq.HEARTBEAT_IVL, int(HEARTBEAT_SECONDS * 1000)),
                           (zmq.HEARTBEAT_TIMEOUT, int(HEARTBEAT_TIMEOUT * 1000))):
            sock.setsockopt(opt, value)
        sock.setsockopt(zmq.ZAP_DOMAIN, b"telemetry")  # every connection asks the handler below
        if self._curve is not None:
            sock.curve_publickey, sock.curve_secretkey = self._curve[0], self._curve[1]
            sock.curve_server = True
        self.socket = sock
        self._monitor = sock.get_monitor_socket(zmq.EVENT_ACCEPTED | zmq.EVENT_DISCONNECTED)
        if not bind:
            return endpoint
        sock.bind(endpoint)
        self._bound = True
        return sock.getsockopt_string(zmq.LAST_ENDPOINT)

    def _reopen(self, flooders):
        """After a flood: the socket closed (its queue with it) and bound again; the
        flooding addresses banned."""
        self.floods += 1
        now = self._clock()
        if len(self._banned) > MAX_BANNED:  # many addresses: forget those whose ban has long run out
            self._banned = {a: b for a, b in self._banned.items() if b[0] + BAN_MEMORY > now}
        for address in flooders:
            _, seconds = self._banned.get(address, (0.0, self.ban_seconds / 2))
            self._banned[address] = (now + 2 * seconds, 2 * seconds)
        self._monitor.close(0)
        self.socket.close(0)
        self.connections = 0
        self._open(self.endpoint, bind=False)
        self._bound = False  # libzmq closes the old listener in its own time: bind() is retried each cycle

    def _bind(self):
        try:
            self.socket.bind(self.endpoint)
            self._bound = True
        except zmq.ZMQError:
            pass

    def publish(self, topic, payload, t):
        """Send one message; never blocks. Returns False when it was dropped."""
        payload = dict(payload, schema=SCHEMA_VERSION, t=float(t))
        frames = [topic.encode(), self._packer.pack(payload)]
        if self._three_part:
            frames.append(f"{t:.6f}".encode())
        try:
            self.socket.send_multipart(frames, flags=zmq.NOBLOCK, copy=True)
        except zmq.ZMQError:  # zmq.Again (the queue is full) among them
            self.dropped += 1
            return False
        self.sent += 1
        return True

    # -- the peers: once per cycle, never blocking ----------------------------------
    def serve(self):
        """Count connections, answer connection requests, take subscriptions (bounded work;
        a socket with nothing waiting costs one EVENTS query, not a failed read)."""
        if not self._bound:
            self._bind()
        if self._monitor.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            self._count_connections()
        if self._zap.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            self._admit()
        if self.socket.getsockopt(zmq.EVENTS) & zmq.POLLIN:
            self._subscribe()

    def _count_connections(self):
        while True:
            try:
                event = monitor_event(self._monitor)
            except zmq.Again:
                return
            self.connections += 1 if event == zmq.EVENT_ACCEPTED else -1 if event == zmq.EVENT_DISCONNECTED else 0

    def _admit(self):
        for _ in range(AUTH_PER_CYCLE):
            try:
                request = self._zap.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            address = request[3].decode("ascii", "replace") if len(request) >= 6 else ""
            banned = self._banned.get(address)
            if banned is not None and banned[0] <= self._clock():
                banned = None  # served its time (the next flood doubles it)
            ok = len(request) >= 6 and self.connections <= self.max_subscribers and banned is None
            if ok and self._curve is not None:
                ok = request[5] == b"CURVE" and len(request) >= 7 and len(request[6]) == 32 \
                    and z85.encode(request[6]) in self._curve[2]
            if not ok:
                self.refused_connections += 1
            request_id = request[1] if len(request) > 1 else b""
            self._zap.send_multipart([b"1.0", request_id, b"200" if ok else b"400", b"OK" if ok else b"refused",
                                      b"", b""])

    def _subscribe(self):
        senders = {}  # peer address -> subscription messages this cycle (libzmq tags each with its sender)
        for _ in range(SUBSCRIPTIONS_PER_CYCLE + 1):
            try:
                frame = self.socket.recv(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            message = frame.bytes
            try:
                address = frame.get("Peer-Address")
            except zmq.ZMQError:  # libzmq's own unsubscriptions for a peer that left carry no metadata
                address = None
            if address is not None:
                senders[address] = senders.get(address, 0) + 1
            topic = message[1:]
            if not message or message[0] not in (0, 1) or topic not in _PREFIXES:
                self.refused_subscriptions += 1
                continue
            option = zmq.SUBSCRIBE if message[0] == 1 else zmq.UNSUBSCRIBE
            for each in _EVERY_TOPIC if topic == b"" else (topic,):  # "": every topic but the opt-in ones
                self.socket.setsockopt(option, each)
        # more than an honest cycle's worth, and still coming: a flood, from whoever sent most of it
        self._reopen([a for a, n in senders.items() if n > SUBSCRIPTIONS_PER_CYCLE // 4])

    def counters(self):
        return {"telemetry_sent": self.sent, "telemetry_dropped": self.dropped,
                "telemetry_connections": self.connections, "telemetry_refused_connections": self.refused_connections,
                "telemetry_refused_subscriptions": self.refused_subscriptions, "telemetry_floods": self.floods,
                "telemetry_banned": sum(until > self._clock() for until, _ in self._banned.values())}

    def close(self):
        for s in (self._monitor, self.socket, self._zap):
            if s is not None and not s.closed:
                s.close(0)
        self._ctx.term()


# -- payloads: plain maps of numbers (see docs/telemetry.md) ---------------------

def pose_payload(estimate, cycle):
    e = estimate
    return {"x": float(e.x), "y": float(e.y), "theta": float(e.theta), "confidence": float(e.confidence),
            "sigma_x": float(np.sqrt(max(e.cov[0, 0], 0.0))), "sigma_y": float(np.sqrt(max(e.cov[1, 1], 0.0))),
            "sigma_theta": float(np.sqrt(max(e.cov[2, 2], 0.0))), "cov_xy": float(e.cov[0, 1]), "cycle": cycle}


def particles_payload(pose, p, count):
    """An evenly strided subsample of `count` particles (x, y, theta, p lists)."""
    n = pose.shape[1]
    idx = np.linspace(0, n - 1, min(count, n)).astype(int)
    return {"x": np.round(pose[0, idx], 4).tolist(), "y": np.round(pose[1, idx], 4).tolist(),
            "theta": np.round(pose[2, idx], 4).tolist(), "p": np.round(p[idx], 4).tolist(), "n": n}


def as_number(v, default=float("nan")):
    """v as a float when it is a number (not a bool), else `default`."""
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else default


def observations_payload(observations, field_index):
    """One camera frame's observations; landmark ids become their field index
    (numbers plot, strings do not), distance NaN when unknown. Observations of
    unknown landmarks or without a numeric bearing (bad sensor data) are left out."""
    out = {"landmark": [], "bearing": [], "distance": [], "confidence": []}
    for o in observations:
        if not isinstance(o, dict):
            continue
        lid = o.get("landmark")
        i = field_index.get(lid) if isinstance(lid, (str, int)) and not isinstance(lid, bool) else None
        bearing = as_number(o.get("bearing"))
        if i is None or bearing != bearing:
            continue
        out["landmark"].append(i)
        out["bearing"].append(bearing)
        out["distance"].append(as_number(o.get("distance")))
        out["confidence"].append(as_number(o.get("confidence"), 1.0))
    out["count"] = len(out["landmark"])
    return out


def scan_payload(rec, count):
    """A laser scan thinned to at most `count` beams at one stride (so still a scan:
    `angle_min`, `angle_increment` rad, scanner frame), `ranges` (m, 0 where nothing
    returned), `reflector` (0/1), and `beams` the scan's own size."""
    ranges = np.asarray(rec["ranges"], float)
    n = len(ranges)
    stride = max(1, -(-n // count))
    kept = ranges[::stride]
    reflector = rec.get("reflector")
    flags = np.asarray(reflector, float)[::stride] if isinstance(reflector, list) and len(reflector) == n \
        else np.zeros(len(kept))
    return {"angle_min": float(rec["angle_min"]), "angle_increment": float(rec["angle_increment"]) * stride,
            "ranges": np.round(np.where(np.isfinite(kept), kept, 0.0), 3).tolist(),
            "reflector": flags.astype(int).tolist(), "beams": n}


def thumbnail_payload(classes, names):
    """A (downsampled) segmented frame: `classes` a flat list of class indices row
    by row, `width`, `height`, `names` the class names by index."""
    return {"width": int(classes.shape[1]), "height": int(classes.shape[0]), "classes": classes.ravel().tolist(),
            "names": list(names)}


# the subscriber's side (legged-mcl listen, view): one message back into (topic, payload, t)
MAX_MESSAGE = 4 * 1024 * 1024  # bytes per telemetry message: the largest (static, thumbnail) are a few kB


def subscriber(endpoint, topics=(b"",), hwm=64):
    """A ZMQ SUB socket connected to a robot's telemetry and subscribed to `topics` (""
    is every topic but the opt-in ones), with this schema's message size limit and
    linger 0; a ConfigError naming the endpoint when it cannot connect."""
    sock = zmq.Context.instance().socket(zmq.SUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVHWM, hwm)
    sock.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE)
    try:
        sock.connect(endpoint)
    except zmq.ZMQError as e:
        sock.close(0)
        raise ConfigError(f"{endpoint}: cannot connect: {e}") from None
    for topic in topics:
        sock.setsockopt(zmq.SUBSCRIBE, topic)
    return sock


def decode(frames):
    """(topic, payload, t) of one message in either framing; raises ValueError when it
    does not follow the schema."""
    if len(frames) not in (2, 3):
        raise ValueError(f"expected 2 or 3 frames, got {len(frames)}")
    topic = frames[0].decode("ascii", "replace")
    try:
        payload = unpack(frames[1], MAX_MESSAGE)
        t = float(frames[2].decode("ascii")) if len(frames) == 3 else None
    except Exception as e:  # any undecodable message is one bad message, counted by the caller
        raise ValueError(f"undecodable {topic} message: {type(e).__name__}") from None
    if not isinstance(payload, dict):
        raise ValueError(f"{topic} payload is not a map")
    if t is None:
        t = as_number(payload.get("t"))
        if t != t:
            raise ValueError(f"{topic} payload has no time `t`")
    return topic, payload, t
