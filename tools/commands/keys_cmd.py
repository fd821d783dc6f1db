"""`legged-mcl keys --out DIR --name NAME`: a CURVE key pair for the control channel
(onboard/runtime/control.py): DIR/NAME.key (public: give it to the other side) and
DIR/NAME.key_secret (keep it). The robot's goes in [runtime] control_secret_key;
each client's public key goes in the robot's control_clients directory."""

from pathlib import Path

from onboard.errors import LeggedMclError



def add_arguments(p):
    p.add_argument("--out", metavar="DIR", required=True, help="directory for NAME.key and NAME.key_secret")
    p.add_argument("--name", default="robot", help="key name (default robot; e.g. laptop for a client)")


def run(args):
    import zmq.auth

    out = Path(args.out)
    if (out / f"{args.name}.key_secret").exists():
        raise LeggedMclError(f"{out / (args.name + '.key_secret')}: exists; not overwriting a key")
    try:
        out.mkdir(parents=True, exist_ok=True)
        public, secret = zmq.auth.create_certificates(str(out), args.name)
        Path(secret).chmod(0o600)
    except OSError as e:
        raise LeggedMclError(f"{out}: cannot write keys: {e.strerror}") from None
    print(f"wrote {public} (public) and {secret} (secret, mode 600)")
    return 0
