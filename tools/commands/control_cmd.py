"""`legged-mcl control ENDPOINT COMMAND [ARGS] --server-key ROBOT.key --key CLIENT.key_secret`:
one request over the robot's CURVE-authenticated control channel (onboard/runtime/control.py).

  set-pose X Y THETA [SIGMA_XY SIGMA_THETA] | relocalize | set-condition NAME | record-start NAME | record-stop | status

record-start NAME records to the robot's [runtime] recordings directory, NAME.log (never over a file).
"""

import json

from onboard.errors import LeggedMclError



def add_arguments(p):
    p.add_argument("endpoint", metavar="ENDPOINT", help="e.g. tcp://robot:5557")
    p.add_argument("command", choices=("set-pose", "relocalize", "set-condition", "record-start", "record-stop",
                                       "status"))
    p.add_argument("args", nargs="*", help="set-pose: X Y THETA [SIGMA_XY SIGMA_THETA] (m, m, rad); set-condition: NAME; record-start: NAME (a file name in the robot's recordings directory)")
    p.add_argument("--server-key", metavar="ROBOT.key", required=True, help="the robot's public key")
    p.add_argument("--key", metavar="CLIENT.key_secret", required=True, help="this client's secret key")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the reply")


def message(command, args):
    cmd = command.replace("-", "_")
    need = {"set_pose": (3, 5), "set_condition": (1,), "record_start": (1,)}.get(cmd, (0,))
    if len(args) not in need:
        raise LeggedMclError(f"{command} takes {' or '.join(map(str, need))} argument(s), got {len(args)}")
    if cmd == "set_pose":
        try:
            values = [float(a) for a in args]
        except ValueError:
            raise LeggedMclError("set-pose takes X Y THETA [SIGMA_XY SIGMA_THETA] as numbers") from None
        out = {"cmd": cmd, "x": values[0], "y": values[1], "theta": values[2]}
        if len(values) == 5:
            out.update(sigma_xy=values[3], sigma_theta=values[4])
        return out
    if cmd == "set_condition":
        return {"cmd": cmd, "condition": args[0]}
    if cmd == "record_start":
        return {"cmd": cmd, "name": args[0]}
    return {"cmd": cmd}


def run(args):
    from onboard.runtime.control import request

    try:
        reply = request(args.endpoint, message(args.command, args.args), args.server_key, args.key, args.timeout)
    except (OSError, ValueError) as e:
        raise LeggedMclError(f"{args.endpoint}: {e}") from None
    if reply is None:
        raise LeggedMclError(f"{args.endpoint}: no reply within {args.timeout:g} s (not running, or this key "
                             "is not among the robot's control_clients)")
    print(json.dumps(reply, default=str))
    return 0 if reply.get("ok") else 1
