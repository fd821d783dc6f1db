"""A ZMTP 3.0 subscriber over a plain TCP socket, for the `zmq://` camera
(the wire protocol is RFC 23/ZMTP, NULL security; a libzmq PUB speaks it).

Why not libzmq's SUB: libzmq checks each part of a message against
MAXMSGSIZE but buffers a multipart message whole before the first part can be
read, so a publisher's 200-part message of 1 MB parts costs 200 MB whatever
the reader does. Reading the frames ourselves, every frame header is seen
before its body: a body over `max_bytes`, or a message of more than
`max_parts` parts, closes the connection before any of it is buffered. So
memory is bounded by one part, `max_bytes`, whatever the publisher sends.

Frames (RFC 23): a flags octet (bit 0 MORE, bit 1 LONG: an 8-octet size
follows instead of 1, bit 2 COMMAND), the size, the body. The handshake: a
64-octet greeting each way, then a READY command each way with the socket
type; the subscription is a message whose body is 0x01 and the topic.
"""

import socket
import struct

GREETING = b"\xff" + b"\x00" * 8 + b"\x7f" + bytes([3, 0]) + b"NULL".ljust(20, b"\x00") + b"\x00" + b"\x00" * 31
MORE, LONG, COMMAND = 0x01, 0x02, 0x04


class ProtocolError(Exception):
    """The peer broke the protocol, or a limit: the connection is closed."""


class ZmtpSubscriber:
    """One connection to a PUB at (host, port); `receive()` returns one message
    (a list of part bytes), None when nothing came within the socket's timeout.
    Raises ProtocolError or OSError when the connection must be dropped."""

    def __init__(self, host, port, topic, max_bytes, max_parts=2, timeout=0.05):
        self.max_bytes, self.max_parts = max_bytes, max_parts
        self.sock = socket.create_connection((host, port), timeout=2.0)
        try:
            self.sock.settimeout(2.0)
            self.sock.sendall(GREETING)
            greeting = self._exact(64)
            if greeting[0] != 0xFF or greeting[9] != 0x7F or greeting[10] < 3:
                raise ProtocolError("not a ZMTP 3 peer")
            if greeting[12:32].rstrip(b"\x00") != b"NULL":
                raise ProtocolError(f"the publisher wants {greeting[12:32].rstrip(bytes(1))!r} security, not NULL")
            self._frame(COMMAND, _command(b"READY", {b"Socket-Type": b"SUB"}))
            flags, body = self._read_frame()
            if not flags & COMMAND or not body.startswith(b"\x05READY"):
                raise ProtocolError("no READY from the publisher")
            self._frame(0, b"\x01" + topic)  # the subscription (ZMTP 3.0's form; 3.1 peers take it too)
            self.sock.settimeout(timeout)
        except BaseException:
            self.sock.close()
            raise

    def _frame(self, flags, body):
        if len(body) > 255:
            self.sock.sendall(bytes([flags | LONG]) + struct.pack(">Q", len(body)) + body)
        else:
            self.sock.sendall(bytes([flags, len(body)]) + body)

    def _exact(self, n, first_wait=False):
        """n bytes; None when the first byte does not come within the timeout (first_wait only)."""
        out = bytearray()
        while len(out) < n:
            try:
                chunk = self.sock.recv(min(n - len(out), 65536))
            except socket.timeout:
                if first_wait and not out:
                    return None
                continue  # mid-frame: the rest is on its way
            if not chunk:
                raise ProtocolError("the publisher closed the connection")
            out += chunk
        return bytes(out)

    def _read_frame(self, first_wait=False):
        head = self._exact(1, first_wait)
        if head is None:
            return None
        flags = head[0]
        size = struct.unpack(">Q", self._exact(8))[0] if flags & LONG else self._exact(1)[0]
        if size > self.max_bytes:
            raise ProtocolError(f"a {size}-byte part (the limit is {self.max_bytes})")
        return flags, self._exact(size)

    def receive(self):
        parts = []
        while True:
            frame = self._read_frame(first_wait=not parts)
            if frame is None:
                return None
            flags, body = frame
            if flags & COMMAND:  # PING and the like: nothing for us (a PUB sends none unless told to)
                continue
            parts.append(body)
            if not flags & MORE:
                return parts
            if len(parts) >= self.max_parts:
                raise ProtocolError(f"a message of more than {self.max_parts} parts")

    def close(self):
        self.sock.close()


def _command(name, properties):
    body = bytes([len(name)]) + name
    for key, value in properties.items():
        body += bytes([len(key)]) + key + struct.pack(">I", len(value)) + value
    return body
