"""`legged-mcl plot LOG --out DIR`: PNG plots of a run, replayed through its filter
with the log's recorded settings (tools.viewer.timeline): trajectory against truth,
position error over time, particle count, and cycle time (the loop's per-stage
medians from the log's `stats` records; for a log without them, this replay's
filter time per frame)."""

import sys
from pathlib import Path

import numpy as np

from onboard.errors import LeggedMclError

PLOTS = ("trajectory.png", "error.png", "particles.png", "cycle-time.png")


def add_arguments(p):
    p.add_argument("log", metavar="LOG")
    p.add_argument("--out", metavar="DIR", required=True, help="directory for the PNGs")
    p.add_argument("--map", metavar="YAML", help="a laser robot's map, when the log's is elsewhere")


def run(args):
    try:
        from tools.experiments.experiment_report import _plt, _save
    except ImportError:
        raise LeggedMclError("plot needs matplotlib: pip install -e '.[tools]'") from None
    from tools.viewer.timeline import log_timeline

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise LeggedMclError(f"{out}: cannot create: {e.strerror}") from None
    tl = log_timeline(args.log, args.map)
    if not tl.frames:
        raise LeggedMclError(f"{args.log}: no camera frames or scans to plot")
    plt = _plt()
    f = tl.frames
    t = np.array([x["t"] for x in f])

    fig, ax = plt.subplots(figsize=(7, 5))
    b = tl.world["carpet"] if tl.world["kind"] == "field" else tl.world["bounds"]
    ax.add_patch(plt.Rectangle((b[0], b[2]), b[1] - b[0], b[3] - b[2], fill=False, color="0.6"))
    truth = [x["truth"] for x in f if x["truth"] is not None]
    if truth:
        ax.plot([p[0] for p in truth], [p[1] for p in truth], color="tab:green", lw=1.5, label="truth")
    ax.plot([x["x"] for x in f], [x["y"] for x in f], color="tab:red", lw=0.8, label="estimate")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend()
    ax.set_title("trajectory")
    _save(fig, out / PLOTS[0])

    fig, ax = plt.subplots(figsize=(8, 3.5))
    err = np.array([np.nan if x["error"] is None else x["error"] for x in f]) * 100
    if np.isfinite(err).any():
        ax.plot(t, err, color="tab:red", lw=0.8)
        ax.set_ylabel("position error (cm)")
    else:
        ax.text(0.5, 0.5, "no ground truth in this log", ha="center", transform=ax.transAxes)
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)
    _save(fig, out / PLOTS[1])

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, [x["n"] for x in f], color="tab:blue")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("particles")
    ax.grid(alpha=0.3)
    _save(fig, out / PLOTS[2])

    fig, ax = plt.subplots(figsize=(8, 3.5))
    stages = sorted({k for _, s in tl.stats for k in s if k.endswith("_ms_median")})
    if stages:
        st = [x for x, _ in tl.stats]
        for k in stages:
            ax.plot(st, [s.get(k, np.nan) for _, s in tl.stats], label=k.replace("_ms_median", ""))
        ax.set_ylabel("median ms per cycle (the loop's)")
        ax.legend(fontsize=7, ncol=4)
    else:
        ax.plot(t, [x["filter_ms"] for x in f], color="0.3", lw=0.6)
        ax.set_ylabel("filter ms per frame (this replay)")
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)
    _save(fig, out / PLOTS[3])
    print(f"wrote {', '.join(str(out / p) for p in PLOTS)} ({len(f)} frames)")
    if tl.warning:
        print(f"warning: {tl.warning}", file=sys.stderr)
    return 0
