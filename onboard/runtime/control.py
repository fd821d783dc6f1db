"""The control channel: a separate ZMQ socket for commands, closed by default.

The telemetry PUB socket only sends. Commands go over this REP socket, which
exists only when `[runtime] control` names an endpoint, and then only with
CURVE encryption and authentication: the robot's secret key
(`control_secret_key`, a `.key_secret` file from `legged-mcl keys`) and a
directory of the client public keys it accepts (`control_clients`). A client
without CURVE, or with a key not in that directory, never completes the
handshake: it gets no reply and changes nothing. (The ZAP handler is pyzmq's
ThreadAuthenticator.)

Requests and replies are msgpack maps (at most MAX_REQUEST bytes):
  {"cmd": "set_pose", "x": m, "y": m, "theta": rad}   a Gaussian cloud there
      (optional "sigma_xy": m, "sigma_theta": rad: its spread; default the localizer's)
  {"cmd": "relocalize"}                               global localization again
  {"cmd": "set_condition", "condition": "dst+fa"}     the paper's switches (legged filter)
  {"cmd": "record_start", "name": "match-3"}         start recording [runtime] recordings/match-3.log
                                                      (a plain name; never over an existing file)
  {"cmd": "record_stop"}                              stop and close the recording (in the writer's thread)
  {"cmd": "status"}                                   the stats map
Reply: {"ok": true, ...} or {"ok": false, "error": "one line"}. The loop
serves at most a few requests per cycle, never waiting for one.
"""


import msgpack
import zmq

from onboard.errors import ConfigError, LeggedMclError
from onboard.runtime.keys import load_client_keys, load_server_keys
from onboard.safe_msgpack import unpack

MAX_REQUEST = 64 * 1024  # bytes
PER_CYCLE = 4  # requests served per loop cycle at most
REFUSED = (ValueError, TypeError, KeyError, LeggedMclError)  # what a handler raises for a bad request
COMMANDS = ("set_pose", "relocalize", "set_condition", "record_start", "record_stop", "status")


class _KeySet:
    """pyzmq's credentials provider: a client is admitted when its public key is in the set."""

    def __init__(self, keys):
        self.keys = keys

    def callback(self, domain, key):  # key: the client's public key, z85
        return key in self.keys


class ControlServer:
    """The REP socket, CURVE-authenticated; `serve(handler)` answers pending requests."""

    def __init__(self, endpoint, secret_key_path, clients_dir, context=None):
        from zmq.auth.thread import ThreadAuthenticator

        public, secret = load_server_keys(secret_key_path)
        clients = load_client_keys(clients_dir)  # loaded once, each checked: a broken file is a startup error
        # its own context: a context has one ZAP handler (inproc://zeromq.zap.01), this server's
        self._own_context = context is None
        self.context = context or zmq.Context()
        self.auth = ThreadAuthenticator(self.context)
        self.auth.start()
        # exactly these keys (a callback, not a location: pyzmq reads location "*" as "any key")
        self.auth.configure_curve_callback(domain="*", credentials_provider=_KeySet(clients))
        self.socket = self.context.socket(zmq.REP)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.MAXMSGSIZE, MAX_REQUEST)
        self.socket.curve_secretkey = secret
        self.socket.curve_publickey = public
        self.socket.curve_server = True
        try:
            self.socket.bind(endpoint)
        except zmq.ZMQError as e:
            self.close()
            raise ConfigError(f"{endpoint}: cannot bind the control socket: {e}") from None
        self.endpoint = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)
        self.served = self.bad = 0

    def serve(self, handler):
        """Answer up to PER_CYCLE waiting requests with handler(request) -> reply map."""
        for _ in range(PER_CYCLE):
            try:
                raw = self.socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                return
            try:
                request = unpack(raw, MAX_REQUEST)
                if not isinstance(request, dict) or request.get("cmd") not in COMMANDS:
                    raise ValueError(f"unknown command (known: {', '.join(COMMANDS)})")
                reply = handler(request)
                self.served += 1
            except REFUSED as e:  # a bad request: answered, counted
                self.bad += 1
                reply = {"ok": False, "error": str(e)}
            try:
                self.socket.send(msgpack.packb(reply, use_bin_type=True), zmq.NOBLOCK)
            except zmq.ZMQError:
                self.bad += 1  # the client went away; REP is ready for the next one after a send attempt

    def close(self):
        if getattr(self, "socket", None) is not None:
            self.socket.close(0)
            self.socket = None
        if getattr(self, "auth", None) is not None:
            self.auth.stop()
            self.auth = None
        if getattr(self, "_own_context", False) and self.context is not None:
            self.context.term()
            self.context = None


def request(endpoint, message, server_public_key, client_key_path, timeout=2.0, context=None):
    """Send one request with CURVE (the client's .key_secret, the server's public key
    file); the reply map, or None when none came within `timeout` s."""
    from zmq.auth import load_certificate

    server_public, _ = load_certificate(server_public_key)
    public, secret = load_certificate(client_key_path)
    if not secret:
        raise ConfigError(f"{client_key_path}: holds no secret key (use the .key_secret file)")
    ctx = context or zmq.Context.instance()
    s = ctx.socket(zmq.REQ)
    s.setsockopt(zmq.LINGER, 0)
    s.curve_secretkey, s.curve_publickey, s.curve_serverkey = secret, public, server_public
    try:
        s.connect(endpoint)
        s.send(msgpack.packb(message, use_bin_type=True))
        if not s.poll(int(timeout * 1000)):
            return None
        return unpack(s.recv(), MAX_REQUEST)
    finally:
        s.close(0)
