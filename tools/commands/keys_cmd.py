"""`legged-mcl keys --out DIR --name NAME`: a CURVE key pair for the control channel
(onboard/runtime/control.py) and telemetry: DIR/NAME.key (public: give it to the
other side) and DIR/NAME.key_secret (keep it; created mode 600). The robot's goes
in [runtime] control_secret_key (and telemetry_secret_key); each client's public
key goes in the robot's control_clients (telemetry_clients) directory."""

from pathlib import Path

from onboard.errors import LeggedMclError



def add_arguments(p):
    p.add_argument("--out", metavar="DIR", required=True, help="directory for NAME.key and NAME.key_secret")
    p.add_argument("--name", default="robot", help="key name (default robot; e.g. laptop for a client)")


def run(args):
    from onboard.runtime.keys import write_keypair

    out = Path(args.out)
    for existing in (out / f"{args.name}.key", out / f"{args.name}.key_secret"):
        if existing.exists():
            raise LeggedMclError(f"{existing}: exists; not overwriting a key")
    try:
        public, secret = write_keypair(out, args.name)
    except OSError as e:
        raise LeggedMclError(f"{out}: cannot write keys: {e.strerror}") from None
    print(f"wrote {public} (public) and {secret} (secret, created with mode 600)")
    return 0
