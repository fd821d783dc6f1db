"""The experiment report: report.md (our figures beside the paper's, p-values,
the checks the reproduction must pass), results.json (every raw sample) and
PNG plots. Statistics with scipy, plots with matplotlib (the tools extra)."""

import json
import math
import tomllib
from pathlib import Path

import numpy as np

PAPER_FILE = Path(__file__).resolve().parent / "data" / "paper_results.toml"
LABELS = {"none": "None", "hst": "HST", "dst": "DST", "fa": "FA", "dst+fa": "DST+FA", "all": "All",
          "ours": "ours (All + single-landmark reseeding)", "emm": "Extended MM"}
UNSETTLED_CM = 10.0  # Table III: a placement whose estimate moved more than this had not settled
SINCE_BINS = (0, 1, 2, 3, 5, 8, 12, 20, 30)  # s since a disturbance (they come every 30 s)
TTEST = "Student's two-sample t-test, equal variances, two-sided (scipy.stats.ttest_ind), against None"


def _paper():
    with PAPER_FILE.open("rb") as f:
        return tomllib.load(f)


def _pvalue(a, b):
    from scipy.stats import ttest_ind

    if len(a) < 2 or len(b) < 2 or (np.std(a) == 0 and np.std(b) == 0):
        return float("nan")
    return float(ttest_ind(a, b, equal_var=True).pvalue)


def _sd(v):
    """Sample standard deviation; 0 for fewer than two values."""
    return float(np.std(v, ddof=1)) if len(v) > 1 else 0.0


def _fmt_p(p):
    return "-" if not math.isfinite(p) else (f"{p:.2g}" if p >= 1e-15 else "<1e-15")


def _fmt_paper(v):
    if v is None:
        return "n/a"
    return f"{v[0]:g} ± {v[1]:g}" if len(v) > 1 else f"{v[0]:g}"


def _collect(runs, field):
    """Concatenate a per-run list field over runs."""
    out = []
    for r in runs:
        x = r[field]
        out.extend(x if isinstance(x, list) else [x])
    return out


def _table(title, rows, unit_cols, paper, baseline="none"):
    """rows: key -> {col: samples (already scaled)}; unit_cols: [(col, header, paper_key)]."""
    head = "| condition | " + " | ".join(f"{h} | p | paper" for _, h, _ in unit_cols) + " |"
    sep = "|---|" + "---:|---:|---:|" * len(unit_cols)
    lines = [f"### {title}", "", head, sep]
    for key, cols in rows.items():
        cells = []
        for col, _, pkey in unit_cols:
            v = np.asarray(cols[col])
            p = _pvalue(v, np.asarray(rows[baseline][col])) if key != baseline and baseline in rows else float("nan")
            sd = _sd(v)
            cells.append(f"{v.mean():.2f} ± {sd:.2f} | {_fmt_p(p)} | {_fmt_paper(paper.get(pkey, {}).get(key))}")
        lines.append(f"| {LABELS.get(key, key)} | " + " | ".join(cells) + " |")
    return lines + [""]


def write_report(out: Path, results: dict, meta: dict):
    """Write report.md, results.json and plots; return the check lines."""
    paper = _paper()
    (out / "results.json").write_text(json.dumps({"meta": meta, "results": _rounded(results)}, separators=(",", ":")))
    md = ["# Reproduction of the legged-robot MCL paper's experiments", "",
          f"Command: `{meta['command']}`  ", f"Date: {meta['date']}; {meta['runs']} runs per condition; "
          f"seeds from {meta['seed']}; {meta['seconds']:.0f} s on {meta['jobs']} worker(s).", "",
          "Simulator: `hal/sim/simulator.py` at its defaults; the distance correction (FA) is fitted on a "
          "separate simulated calibration run. The paper's six conditions use the paper's reseeding "
          "(triangulation needs two ranged or three seen landmarks, and uses distances only once FA "
          "has corrected them; a fixed few particles, 5 %, replaced every frame); `ours` is condition "
          "All with legged-mcl's default filter, which "
          "also reseeds from a single ranged landmark and replaces up to 25 % as the fit worsens or the best particle "
          "stops explaining what is seen, none while it does.", "",
          f"p-values: {TTEST}. Paper figures are the published ones (`tools/experiments/data/paper_results.toml`); "
          "'n/a' where the source text is illegible.", ""]
    checks = []
    rows = {}
    if "accuracy" in results:
        acc = results["accuracy"]
        rows = {k: {"pos": np.asarray(_collect(acc[k], "position")) * 100,
                    "ang": np.degrees(_collect(acc[k], "angle")),
                    "time": np.asarray(_collect(acc[k], "time"))} for k in _ordered(acc)}
        timeouts = {k: sum(r["timeouts"] for r in acc[k]) for k in acc}
        md += _table("Table I: error at each of the 14 points when the robot believes it has arrived",
                     rows, [("pos", "position (cm)", "position_cm"), ("ang", "angle (deg)", "angle_deg")],
                     {"position_cm": paper["accuracy"]["position_cm"], "angle_deg": paper["accuracy"]["angle_deg"]})
        md += _table("Table II: time per run (s)", rows, [("time", "time (s)", "time_s")],
                     {"time_s": paper["accuracy"]["time_s"]})
        from tools.experiments.paper import POINT_TIMEOUT_S

        md += [f"Points not reached within {POINT_TIMEOUT_S:g} s (error taken there): "
               + ", ".join(f"{LABELS.get(k, k)} {v}" for k, v in timeouts.items()), ""]
        m = {k: rows[k]["pos"].mean() for k in rows}
        p_all = _pvalue(rows["all"]["pos"], rows["none"]["pos"])
        checks += [
            _check("accuracy: All position error at least 50 % below None, p < 0.05",
                   m["all"] <= 0.5 * m["none"] and p_all < 0.05, f"{m['all']:.1f} vs {m['none']:.1f} cm, p={_fmt_p(p_all)}"),
            _check("accuracy: All angle error below None", rows["all"]["ang"].mean() < rows["none"]["ang"].mean(),
                   f"{rows['all']['ang'].mean():.2f} vs {rows['none']['ang'].mean():.2f} deg"),
            _check("accuracy: DST worse than None", m["dst"] > m["none"], f"{m['dst']:.1f} vs {m['none']:.1f} cm"),
            _check("accuracy: FA better than None", m["fa"] < m["none"], f"{m['fa']:.1f} vs {m['none']:.1f} cm"),
            _check("accuracy: DST+FA better than None", m["dst+fa"] < m["none"], f"{m['dst+fa']:.1f} vs {m['none']:.1f} cm"),
        ]
        _boxplot(out / "accuracy.png", rows, [("pos", "position error (cm)"), ("ang", "angle error (deg)")],
                 "Accuracy at the 14 points")
    if "stability" in results:
        st = results["stability"]
        srows = {k: {"pos": np.asarray(_collect(st[k], "position")) * 100, "ang": np.degrees(_collect(st[k], "angle"))}
                 for k in _ordered(st)}
        md += _table("Table III: deviation of the estimate standing 20 s at each point after 10 s to settle",
                     srows, [("pos", "position (cm)", "position_cm"), ("ang", "angle (deg)", "angle_deg")],
                     {"position_cm": paper["stability"]["position_cm"], "angle_deg": paper["stability"]["angle_deg"]})
        md += ["Per condition: the median deviation, and the placements (of "
               f"{len(next(iter(srows.values()))['pos'])}) whose estimate moved more than {UNSETTLED_CM:g} cm "
               "while being recorded, the largest in brackets: "
               + "; ".join(f"{LABELS[k]} {np.median(v['pos']):.2f} cm, {int((v['pos'] > UNSETTLED_CM).sum())} "
                           f"({v['pos'].max():.0f} cm)" for k, v in srows.items()), ""]
        ms = {k: srows[k]["pos"].mean() for k in srows}
        checks += [
            _check("stability: All deviation below None", ms["all"] < ms["none"], f"{ms['all']:.2f} vs {ms['none']:.2f} cm"),
            _check("stability: DST the worst", max(ms, key=ms.get) == "dst",
                   ", ".join(f"{LABELS[k]} {v:.2f}" for k, v in ms.items())),
        ]
        _boxplot(out / "stability.png", srows, [("pos", "deviation (cm)"), ("ang", "deviation (deg)")], "Stability")
    if "keeper" in results:
        ke = results["keeper"]
        krows = {k: {"pos": np.asarray(_collect(ke[k], "position")) * 100, "ang": np.degrees(_collect(ke[k], "angle")),
                     "time": np.asarray(_collect(ke[k], "time"))} for k in ("none", "emm") if k in ke}
        md += _table("Table IV: keeper returning from the centre, without and with the extended motion model",
                     krows, [("pos", "position (cm)", "position_cm"), ("ang", "angle (deg)", "angle_deg"),
                             ("time", "time (s)", "time_s")],
                     {k: paper["keeper"][k] for k in ("position_cm", "angle_deg", "time_s")})
        mk = {k: krows[k]["pos"].mean() for k in krows}
        pk = _pvalue(krows["emm"]["pos"], krows["none"]["pos"])
        checks.append(_check("keeper: the extended motion model lowers the error, p < 0.05",
                             mk["emm"] < mk["none"] and pk < 0.05, f"{mk['emm']:.1f} vs {mk['none']:.1f} cm, p={_fmt_p(pk)}"))
    if "recovery" in results:
        rec = results["recovery"]
        for col, title, pkey, scale in (("position", "Table V: distance error (cm)", "position_cm", 100.0),
                                        ("angle", "Table VI: angle error (deg)", "angle_deg", 180 / math.pi)):
            md += [f"### {title}, sampled twice per second, disturbed every 30 s", "",
                   "| condition | " + " | ".join(f"{d} | p | paper" for d in ("undisturbed", "colliding", "kidnapped")) + " |",
                   "|---|" + "---:|---:|---:|" * 3]
            for c in ("none", "hst", "dst+fa", "all", "ours"):
                cells = []
                for d in ("undisturbed", "collision", "kidnap"):
                    if f"{c}/{d}" not in rec:
                        cells.append("- | - | -")
                        continue
                    v = np.asarray(_collect(rec[f"{c}/{d}"], col)) * scale
                    base = np.asarray(_collect(rec[f"none/{d}"], col)) * scale
                    p = _pvalue(v, base) if c != "none" else float("nan")
                    cells.append(f"{v.mean():.2f} ± {v.std(ddof=1):.2f} | {_fmt_p(p)} | "
                                 f"{_fmt_paper(paper['recovery'][pkey].get(c, {}).get(d))}")
                md.append(f"| {LABELS[c]} | " + " | ".join(cells) + " |")
            md.append("")
        md += _since_table(rec, "kidnap", "Distance error (cm) by seconds since the last kidnapping")
        kid = {c: np.mean(_collect(rec[f"{c}/kidnap"], "position")) * 100 for c in ("none", "all", "ours")
               if f"{c}/kidnap" in rec}
        checks.append(_check("recovery: kidnapped All error at most a third of None", kid["all"] <= kid["none"] / 3,
                             f"{kid['all']:.1f} vs {kid['none']:.1f} cm"))
        _recovery_plot(out / "recovery.png", rec)
    md += ["## Checks", "", *[f"- {c}" for c in checks], ""]
    (out / "report.md").write_text("\n".join(md))
    return checks


def _since_table(rec, disturbance, title):
    """Mean distance error per interval of time since the last disturbance (SINCE_BINS, s)."""
    edges = list(zip(SINCE_BINS[:-1], SINCE_BINS[1:]))
    md = [f"{title}:", "", "| condition | " + " | ".join(f"{a:g}-{b:g}" for a, b in edges) + " |",
          "|---|" + "---:|" * len(edges)]
    for c in ("none", "hst", "dst+fa", "all", "ours"):
        if f"{c}/{disturbance}" not in rec:
            continue
        pos = np.asarray(_collect(rec[f"{c}/{disturbance}"], "position")) * 100
        # samples fall on the bin edges (every 0.5 s): rounded, so float noise in the clock picks no side
        since = np.round(np.asarray(_collect(rec[f"{c}/{disturbance}"], "since")), 6)
        cells = []
        for a, b in edges:
            sel = (since >= a) & (since < b)
            cells.append(f"{pos[sel].mean():.0f}" if sel.any() else "-")
        md.append(f"| {LABELS[c]} | " + " | ".join(cells) + " |")
    return md + [""]


def _rounded(x, digits=5):
    """Raw samples to 5 decimals (10 um, 0.6 mdeg): plenty, and a third of the size."""
    if isinstance(x, float):
        return round(x, digits)
    if isinstance(x, list):
        return [_rounded(v, digits) for v in x]
    if isinstance(x, dict):
        return {k: _rounded(v, digits) for k, v in x.items()}
    return x


def _ordered(d):
    order = ["none", "hst", "dst", "fa", "dst+fa", "all", "ours"]
    return [k for k in order if k in d]


def _check(what, ok, detail):
    return f"{'PASS' if ok else 'FAIL'}: {what} ({detail})"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    """Lay out, write (PNG, 100 dpi) and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    _plt().close(fig)


def _boxplot(path, rows, cols, title):
    plt = _plt()
    fig, axes = plt.subplots(1, len(cols), figsize=(5 * len(cols), 4))
    for ax, (col, label) in zip(np.atleast_1d(axes), cols):
        keys = list(rows)
        ax.boxplot([rows[k][col] for k in keys], showfliers=False)
        ax.set_xticks(range(1, len(keys) + 1), [LABELS.get(k, k).split(" (")[0] for k in keys], rotation=30)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title)
    _save(fig, path)


def _recovery_plot(path, rec):
    """Mean position error against the time since the last disturbance (1 s bins)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, d in zip(axes, ("collision", "kidnap")):
        for c in ("none", "hst", "dst+fa", "all", "ours"):
            if f"{c}/{d}" not in rec:
                continue
            since = np.asarray(_collect(rec[f"{c}/{d}"], "since"))
            pos = np.asarray(_collect(rec[f"{c}/{d}"], "position")) * 100
            ok = since >= 0
            bins = np.floor(since[ok]).astype(int)
            if not len(bins):
                continue
            mean = np.bincount(bins, weights=pos[ok]) / np.maximum(np.bincount(bins), 1)
            ax.plot(np.arange(len(mean)) + 0.5, mean, label=LABELS[c].split(" (")[0])
        ax.set_title(f"{d}: error after the disturbance")
        ax.set_xlabel("time since disturbance (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean position error (cm)")
    axes[1].legend()
    _save(fig, path)
