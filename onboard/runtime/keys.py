"""CURVE keys for the control channel and telemetry, loaded with one-line errors.

Key files are ZeroMQ's certificate format (`legged-mcl keys` writes them):
NAME.key holds a public key, NAME.key_secret the public and the secret one.
A secret key file must be readable by its owner alone (as ssh insists): one
that others can read is refused, since anyone who read it can impersonate the
robot. A directory of client keys admits exactly the public keys in its
`*.key` files; a file there that is not a key is an error naming it at
startup (it would otherwise lock out every client while the robot runs).
"""

import os
import stat
from pathlib import Path

from onboard.errors import ConfigError
from onboard.safe_files import read_regular

MAX_KEY_FILE = 64 * 1024  # bytes: a certificate is a few hundred


def _certificate(path):
    """(public, secret or None) of a certificate file, z85 bytes; ConfigError naming it."""
    from zmq.auth import load_certificate

    try:
        read_regular(path, MAX_KEY_FILE)  # a regular file of sane size: never a FIFO or /dev/zero
        public, secret = load_certificate(str(path))
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not a CURVE key file: {getattr(e, 'strerror', None) or e}") from None
    if public is None or len(public) != 40:
        raise ConfigError(f"{path}: not a CURVE key file (no 40-character public key)")
    return public, secret


def public_key(path):
    """The public key (z85) of a .key file."""
    return _certificate(Path(path))[0]


def load_server_keys(secret_key_path):
    """(public, secret) of the robot's .key_secret file, refused when others can read it."""
    if not secret_key_path:
        raise ConfigError("CURVE needs the robot's secret key file (make one with `legged-mcl keys`)")
    path = Path(secret_key_path)
    public, secret = _certificate(path)
    if not secret:
        raise ConfigError(f"{path}: holds no secret key (use the .key_secret file)")
    mode = path.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"{path}: the secret key is accessible by others (mode {stat.S_IMODE(mode):o}); "
                          f"chmod 600 {path}")
    return public, secret


def load_client_keys(directory):
    """The set of client public keys (z85 bytes) in `directory`'s *.key files."""
    if not directory:
        raise ConfigError("CURVE needs a directory of client public keys")
    d = Path(directory)
    if not d.is_dir():
        raise ConfigError(f"{d}: must be a directory of client public keys (*.key files)")
    keys = {_certificate(p)[0] for p in sorted(d.glob("*.key"))}
    if not keys:
        raise ConfigError(f"{d}: holds no client public key (*.key): no client could connect")
    return keys


def write_keypair(directory, name):
    """NAME.key (mode 644) and NAME.key_secret (created with mode 600: never readable
    by others, not even for a moment); refuses to overwrite either. Returns both paths."""
    import zmq

    public, secret = zmq.curve_keypair()
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = d / f"{name}.key", d / f"{name}.key_secret"
    for path, mode, secret_part in ((paths[1], 0o600, secret), (paths[0], 0o644, None)):
        body = ("#   ZeroMQ CURVE certificate (legged-mcl keys)\n"
                + ("#   the SECRET key: keep it on this machine, mode 600\n" if secret_part else "")
                + "metadata\ncurve\n" + f'    public-key = "{public.decode()}"\n'
                + (f'    secret-key = "{secret_part.decode()}"\n' if secret_part else ""))
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        with os.fdopen(fd, "w") as f:
            f.write(body)
    return paths
