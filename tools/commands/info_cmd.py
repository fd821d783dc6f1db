"""`legged-mcl info LOG [--json] [--no-verify]`: what a log holds, as `rosbag info`
and `mcap info` say it: its size and version, when it ran (the header's wall clock)
and for how long, the robot (legged or laser), its field or map and settings, the
machine that recorded it, the records of each type with their rates, the gaps
(recordings resumed after a full disk, and stretches without a camera frame or
scan), the records that failed validation or damage at its end, and whether a
replay verifies against the robot's estimates (replay --verify; --no-verify skips
that replay).
"""

import json
import os

from onboard.errors import LeggedMclError
from onboard.logs import records as R
from onboard.logs.log_format import LogReader, utc_text, wall_clock_start

SILENCE = 1.0  # s: a stretch longer than this (and five typical intervals) without a sensor record is a gap


def add_arguments(p):
    p.add_argument("log", metavar="LOG")
    p.add_argument("--json", action="store_true", help="print it as one JSON object")
    p.add_argument("--no-verify", action="store_true", help="skip the replay that checks the robot's estimates")


def describe(path, verify=True):
    """What `info` says about the log at `path`, as a dict (LogError for what is not a log)."""
    reader = LogReader(path)
    header = reader.header
    counts, first, last, sensor_t, gaps, trailer = {}, {}, {}, [], [], None
    for rec in reader:
        kind, t = rec["type"], rec["t"]
        counts[kind] = counts.get(kind, 0) + 1
        first.setdefault(kind, t)
        last[kind] = t
        if kind in R.SENSOR_RECORDS:
            sensor_t.append(t)
        elif kind == R.GAP:
            gaps.append({"t": t, "dropped": rec.get("dropped"), "reason": rec.get("reason")})
        elif kind == R.RECORDING:
            trailer = {k: rec.get(k) for k in ("written", "dropped", "invalid")}
    start = min(first.values(), default=0.0)
    end = max(last.values(), default=0.0)
    duration = max(end - start, 0.0)
    wall = wall_clock_start(header)
    out = {"path": str(path), "bytes": os.path.getsize(path), "version": header.get("version"),
           "source": header.get("source"), "hal": header.get("hal"), "duration_s": round(duration, 6),
           "loop_time_s": [start, end], "start_utc": None if wall is None else utc_text(wall + start),
           "end_utc": None if wall is None else utc_text(wall + end),
           **_robot(header, path), "machine": header.get("machine"),
           "records": {k: {"count": n, "rate_hz": round(n / duration, 3) if duration > 0 and n > 1 else None,
                           "first_t": first[k], "last_t": last[k]} for k, n in sorted(counts.items())},
           "recording_gaps": gaps, "sensor_silences": _silences(sensor_t), "trailer": trailer,
           "bad_records": reader.skipped, "damage": reader.damage}
    if verify:
        out["verifies"] = _verifies(path, counts)
    return out


def _robot(header, path):
    """The robot, its world and settings as the header records them."""
    from onboard.runtime.settings import settings_from_header

    try:
        s = settings_from_header(header, where=f"{path}: header")
    except LeggedMclError as e:
        return {"robot": None, "settings_error": str(e)}
    if s.kind == "laser":
        world = {"map": s.map}
        robot = {"kind": "laser", "particles": s.particles()}
    else:
        f = s.field
        world = {"field": f.name, "landmarks": len(f.landmarks), "field_inline": isinstance(header.get("field"), dict)}
        cfg = s.filter_config()
        robot = {"kind": "legged", "camera": "frames" if header.get("camera") == "frames" else "landmarks",
                 "condition": cfg.condition, "particles": cfg.particles,
                 "distances": cfg.sensor.distances, "calibration": not s.calibration.is_identity}
    return {"robot": {**robot, "seed": s.seed, "recorded_settings": "robot" in header}, **world,
            "notes": list(s.notes)}


def _silences(times):
    """Stretches without a sensor record longer than SILENCE s and five typical intervals."""
    if len(times) < 3:
        return []
    dt = sorted(b - a for a, b in zip(times, times[1:]))
    typical = dt[len(dt) // 2]
    limit = max(SILENCE, 5 * typical)
    return [{"from_t": a, "seconds": round(b - a, 3)} for a, b in zip(times, times[1:]) if b - a > limit]


def _verifies(path, counts):
    """Whether a replay reproduces the robot's estimates (replay --verify), or why it cannot say."""
    from onboard.runtime.driver import replay
    from onboard.runtime.settings import build_driver, settings_from_header
    from tools.commands.replay_cmd import verification_for

    if not counts.get(R.ESTIMATE):
        return {"verified": None, "why": "no estimate records: not a runtime recording"}
    reader = LogReader(path)
    driver = build_driver(settings_from_header(reader.header, where=f"{path}: header"))
    check = verification_for(reader.header)
    for rec, step in replay(driver, reader):
        check.check(rec, step, driver)
        if check.parted:
            break
    return check.result()


def run(args):
    info = describe(args.log, verify=not args.no_verify)
    if args.json:
        print(json.dumps(info, indent=1, default=str, allow_nan=False))
        return 0
    print("\n".join(text_lines(info)))
    return 0


def text_lines(i):
    mb = i["bytes"] / 1e6
    lines = [f"path:        {i['path']} ({mb:.1f} MB, log version {i['version']})",
             f"source:      {i['source']}" + (f", hal {i['hal']}" if i.get("hal") else "")]
    start, end = i["loop_time_s"]
    when = f"{i['start_utc']} .. {i['end_utc']}" if i["start_utc"] else "no wall clock recorded (loop time only)"
    lines += [f"duration:    {i['duration_s']:.1f} s (loop time {start:.3f} .. {end:.3f} s)", f"started:     {when}"]
    r = i.get("robot")
    if r is None:
        lines.append(f"robot:       ? ({i.get('settings_error')})")
    elif r["kind"] == "laser":
        lines.append(f"robot:       laser, map {i['map']}, {r['particles']} particles, seed {r['seed']}")
    else:
        lines.append(f"robot:       legged ({r['camera']}), field {i['field']} ({i['landmarks']} landmarks"
                     f"{', inline' if i['field_inline'] else ''}); condition {r['condition']}, {r['particles']} "
                     f"particles, seed {r['seed']}, distances {r['distances']}, "
                     f"{'calibrated' if r['calibration'] else 'no distance calibration'}")
    if r is not None and not r["recorded_settings"]:
        lines.append("             (no robot config recorded: a replay takes the defaults)")
    for note in i.get("notes") or []:
        lines.append(f"note:        {note}")
    m = i.get("machine")
    lines.append(f"machine:     {m.get('arch')}, {m.get('cpu')}; python {m.get('python')}, numpy {m.get('numpy')} "
                 f"({' '.join(m.get('numpy_baseline') or [])}, dispatch {' '.join(m.get('numpy_dispatch') or []) or 'none'})"
                 if isinstance(m, dict) else "machine:     not recorded")
    lines.append(f"records:     {sum(v['count'] for v in i['records'].values())}")
    width = max([len(k) for k in i["records"]] + [4])
    for kind, v in i["records"].items():
        rate = f"{v['rate_hz']:8.2f} Hz" if v["rate_hz"] is not None else "        -"
        lines.append(f"  {kind:<{width}} {v['count']:8d} {rate}")
    gaps, quiet = i["recording_gaps"], i["sensor_silences"]
    lines.append("gaps:        " + (", ".join(f"recording resumed at t={g['t']:.3f} ({g['dropped']} records dropped)"
                                         for g in gaps) or "no recording gaps"))
    if quiet:
        worst = max(quiet, key=lambda q: q["seconds"])
        lines.append(f"             {len(quiet)} stretch(es) without a camera frame or scan over {SILENCE:g} s "
                     f"(longest {worst['seconds']:.1f} s from t={worst['from_t']:.3f})")
    lines.append(f"bad records: {i['bad_records']} (skipped)" + (f"; {i['damage']}" if i["damage"] else ""))
    if i["trailer"]:
        tr = i["trailer"]
        lines.append(f"trailer:     {tr['written']} written, {tr['dropped']} dropped, {tr['invalid']} invalid")
    else:
        lines.append("trailer:     none (a recording cut short, or not a runtime recording)")
    v = i.get("verifies")
    if v is not None:
        lines.append(f"verifies:    {_verdict(v)}")
    return lines


def _verdict(v):
    if v["verified"] is None:
        return f"- ({v['why']})"
    if v["mode"] == "bit for bit":
        return (f"yes: all {v['estimates']} estimates bit for bit" if v["verified"] else
                f"NO: the replay parts from the robot at record {v['first_failure']} (legged-mcl replay LOG --verify)")
    return (f"{'yes' if v['verified'] else 'NO'}: on other arithmetic ({v['why']}), within {v['tolerance']}: "
            f"largest deviation {100 * v['largest_deviation_m']:.2f} cm, {v['largest_deviation_rad']:.4f} rad")


