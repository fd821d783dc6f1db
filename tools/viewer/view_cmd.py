"""`legged-mcl view SOURCE`: a viewer in the browser, for a log or a live robot.

SOURCE is a log file (replayed through its filter once, at start: tools.viewer.timeline)
or a telemetry address (`tcp://robot:5556`: a ZMQ subscriber keeps the latest
message of each topic, overwriting, so a slow page drops frames and nothing
queues). The server is the standard library's; the page (tools/viewer/static)
is plain HTML and JavaScript with no build step. JSON endpoints:

  /api/meta           the world (field or map), the source, the frame count
  /api/frame?i=K      a log's frame K
  /api/series         a log's per-frame series and its `stats` records (strip charts)
  /api/live           the latest live messages, with a sequence number
"""

import json
import sys
import threading
import time
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlsplit

from onboard.errors import LeggedMclError

from tools.common import for_json

STATIC = Path(__file__).resolve().parent / "static"


def add_arguments(p):
    p.add_argument("source", metavar="SOURCE", help="a log file, or a telemetry address such as tcp://robot:5556")
    p.add_argument("--port", type=int, default=8765, help="port on localhost (0: any free one); default 8765")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--map", metavar="YAML", help="a laser robot's map, when the log's or the robot's is elsewhere")
    p.add_argument("--seed", type=int, help="filter seed for a log (default: the recorded one)")


class LogSource:
    """A log replayed once into frames."""

    kind = "log"

    def __init__(self, path, map_path=None, seed=None):
        from tools.viewer.timeline import log_timeline

        self.timeline = log_timeline(path, map_path, seed)
        if not self.timeline.frames:
            raise LeggedMclError(f"{path}: no camera frames or scans to show")
        self.name = str(path)

    def meta(self):
        tl = self.timeline
        return {"source": "log", "name": self.name, "world": tl.world, "frames": len(tl.frames),
                "t0": tl.frames[0]["t"], "t1": tl.frames[-1]["t"], "warning": tl.warning}

    def frame(self, i):
        frames = self.timeline.frames
        return frames[min(max(i, 0), len(frames) - 1)]

    def initial(self):
        """What the page draws as it loads: the world and the first frame."""
        return {"meta": self.meta(), "frame": self.frame(0)}

    def series(self):
        frames = self.timeline.frames
        stats_keys = sorted({k for _, s in self.timeline.stats for k, v in s.items()
                             if k.endswith("_ms_median") or k in ("overruns", "late_cycles")})
        return {"t": [f["t"] for f in frames], "error": [f["error"] for f in frames],
                "confidence": [f["confidence"] for f in frames], "n": [f["n"] for f in frames],
                "filter_ms": [f["filter_ms"] for f in frames],
                "stats": {"t": [t for t, _ in self.timeline.stats],
                          **{k: [s.get(k) for _, s in self.timeline.stats] for k in stats_keys}}}

    def close(self):
        pass


class LiveSource:
    """A telemetry subscriber: the latest message of each topic, overwritten."""

    kind = "live"

    def __init__(self, endpoint, map_path=None):
        from onboard.runtime.telemetry import decode, subscriber

        self._decode = decode
        self.name, self.map_path = endpoint, map_path
        self.socket = subscriber(endpoint)
        self.latest, self.seq, self.world = {}, 0, None
        self.received_at = {}  # topic -> time.monotonic() of its latest message (how stale it is)
        self.received = self.bad = 0
        self.refused_map = None  # a map path the robot named that the viewer would not open
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._receive, daemon=True)
        self.thread.start()

    def _receive(self):
        while not self._stop.is_set():
            if not self.socket.poll(100):
                continue
            try:
                topic, payload, t = self._decode(self.socket.recv_multipart())
                world = self._world(payload) if topic == "static" else None
            except Exception:  # a malformed message, or one our code chokes on: counted, never fatal
                self.bad += 1
                continue
            with self.lock:
                self.received += 1
                if topic == "static":
                    self.world = world or self.world
                else:
                    self.latest[topic] = dict(payload, t=t)
                    self.received_at[topic] = time.monotonic()
                    if topic == "pose":
                        self.seq += 1

    def _world(self, static):
        from tools.viewer.timeline import world_of_static

        world, refused = world_of_static(static, self.map_path)
        self.refused_map = refused or self.refused_map
        return world

    def meta(self):
        with self.lock:
            return {"source": "live", "name": self.name, "world": self.world, "received": self.received,
                    "bad": self.bad,
                    "warning": f"the robot's map {self.refused_map!r} is not opened from the network: give --map"
                    if self.world is None and self.refused_map else None}

    def live(self):
        """The latest message of each topic, and `age`: seconds since each arrived."""
        now = time.monotonic()
        with self.lock:
            return {"seq": self.seq, "world_known": self.world is not None, **self.latest,
                    "age": {topic: round(now - at, 3) for topic, at in self.received_at.items()}}

    def initial(self):
        return {"meta": self.meta()}

    def close(self):
        self._stop.set()
        self.thread.join(timeout=1.0)
        self.socket.close(0)


IDLE_SECONDS = 10.0  # a connection that sends nothing this long is closed


class Handler(SimpleHTTPRequestHandler):
    """Static files and the JSON API. Only requests whose Host header names this
    server (localhost, a loopback address, or the --host address) are answered: a
    web page elsewhere cannot read the API through DNS rebinding. Idle connections
    time out; a path that is not a plain one is a 400, never an exception."""

    timeout = IDLE_SECONDS

    def __init__(self, *args, source=None, hosts=(), **kw):
        self.source, self.hosts = source, hosts
        super().__init__(*args, directory=str(STATIC), **kw)

    def log_message(self, *args):  # quiet: a page polls 30 times a second
        pass

    def _allowed(self):
        host = (self.headers.get("Host") or "").strip().lower()
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        return name.strip("[]") in self.hosts

    def do_HEAD(self):
        if self._refused():
            return
        return super().do_HEAD()

    def _refused(self):
        if not self._allowed():
            self.send_error(403, "unknown Host")
            return True
        if "\x00" in unquote(self.path) or not self.path.startswith("/"):
            self.send_error(400, "bad path")
            return True
        return False

    def do_GET(self):
        if self._refused():
            return
        url = urlsplit(self.path)
        if url.path in ("/", "/index.html"):
            return self._send(page(self.source), "text/html; charset=utf-8")
        if not url.path.startswith("/api/"):
            return super().do_GET()
        q = parse_qs(url.query)
        src = self.source
        try:
            if url.path == "/api/meta":
                body = src.meta()
            elif url.path == "/api/frame" and src.kind == "log":
                body = src.frame(int(q.get("i", ["0"])[0]))
            elif url.path == "/api/series" and src.kind == "log":
                body = src.series()
            elif url.path == "/api/live" and src.kind == "live":
                body = src.live()
            else:
                return self.send_error(404, "no such endpoint for this source")
        except ValueError:
            return self.send_error(400, "bad query")
        self._send(_dumps(body), "application/json")

    def _send(self, data, content_type):
        self.send_response(200)
        self.send_header("Content-Type", content_type)
        self.send_header("Cache-Control", "no-store")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)


def page(source):
    """index.html with the source's initial state in it (window.INITIAL), so the page draws
    as it loads. `<` is escaped in the JSON: a log's names cannot close the script."""
    html = (STATIC / "index.html").read_text()
    state = _dumps(source.initial()).decode().replace("<", "\\u003c")
    return html.replace("<!--initial-->", f"<script>window.INITIAL = {state};</script>", 1).encode()


def _dumps(body):
    """JSON with NaN and infinities as null (the page's JSON.parse rejects them)."""
    return json.dumps(for_json(body), separators=(",", ":")).encode()


def open_source(source, map_path=None, seed=None):
    if "://" in source and not source.startswith("file://"):
        return LiveSource(source, map_path)
    path = source[len("file://"):] if source.startswith("file://") else source
    if not Path(path).exists():
        raise LeggedMclError(f"{path}: no such log (a live source looks like tcp://robot:5556)")
    return LogSource(path, map_path, seed)


def serve(source, host="127.0.0.1", port=8765):
    """A started server on its own thread: (server, url)."""
    hosts = frozenset({"localhost", "127.0.0.1", "::1", host.lower()})
    try:
        server = ThreadingHTTPServer((host, port), partial(Handler, source=source, hosts=hosts))
    except OSError as e:
        raise LeggedMclError(f"{host}:{port}: cannot serve: {e.strerror}") from None
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://{host}:{server.server_address[1]}/"


def run(args):
    if not 0 <= args.port <= 65535:
        raise LeggedMclError(f"--port must be in 0..65535, got {args.port}")
    source = open_source(args.source, args.map, args.seed)
    server, url = serve(source, args.host, args.port)
    print(f"viewing {source.name} at {url} (Ctrl-C to stop)", flush=True)
    if source.kind == "log" and source.timeline.warning:
        print(f"warning: {source.timeline.warning}", file=sys.stderr)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()
        source.close()
    return 0
