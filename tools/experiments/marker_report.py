"""The corridor experiments' plan and report (`legged-mcl experiment markers...`):
report.md (tables, the checks issue 7 asks for), results.json (every run's
raw numbers) and PNG plots, in the legged-robot report's style."""

import json
import math

import numpy as np

from tools.experiments.experiment_report import _check, _fmt_p, _plt, _pvalue, _rounded, _save, _sd

from onboard.laser.scan_model import COMBINATIONS, ScanModelConfig

GAMMAS = (1.0, 2.0, 5.0, 10.0)
SIGMAS_B = (0.05, 0.1, 0.2)  # m
_D = ScanModelConfig()
DEFAULT_SET = (_D.combination, _D.gamma, _D.sigma_b)  # the defaults: cases 2 and 3 and the KLD row use them
FALSE_REFLECTIONS = 1.0  # spurious reflective patches per scan in the robustness rows
CASES = {"markers-gaussian": "gaussian", "markers-clusters": "clusters", "markers-kidnap": "kidnap"}
MIN_GAIN_CM = 10.0  # case 1: markers must cut the mean error by this much (the paper's figure)


def set_key(combination, gamma, sigma_b):
    return f"{combination} gamma={gamma:g} sigma_b={sigma_b:g}"


def plan_markers(name, runs, seed, quick):
    """Tasks (experiment, key, setup, function, args) for one case or all three."""
    names = list(CASES) if name == "markers" else [name]
    gammas, sigmas = ((DEFAULT_SET[1],), (DEFAULT_SET[2],)) if quick else (GAMMAS, SIGMAS_B)
    tasks = []
    for exp in names:
        for k in range(runs):
            s = seed + k
            if exp == "markers-gaussian":
                tasks.append((exp, "none", "corridor", "run_gaussian", (False, "product", None, None, s)))
                tasks.append((exp, "none kld", "corridor", "run_gaussian", (False, "product", None, None, s, True)))
                tasks.append((exp, set_key(*DEFAULT_SET) + " kld", "corridor", "run_gaussian", (True, *DEFAULT_SET, s, True)))
                for comb in COMBINATIONS:  # robustness: the default set's gamma and sigma_b, spurious reflections
                    tasks.append((exp, f"{set_key(comb, DEFAULT_SET[1], DEFAULT_SET[2])} false", "corridor",
                                  "run_gaussian", (True, comb, DEFAULT_SET[1], DEFAULT_SET[2], s, False,
                                                   FALSE_REFLECTIONS)))
                for comb in COMBINATIONS:
                    for g in gammas:
                        for sb in sigmas:
                            tasks.append((exp, set_key(comb, g, sb), "corridor", "run_gaussian", (True, comb, g, sb, s)))
            else:
                fn = "run_clusters" if exp == "markers-clusters" else "run_kidnap"
                for key, use in (("none", False), ("markers", True)):
                    tasks.append((exp, key, "corridor", fn, (use, s)))
    return tasks


def write_marker_report(out, results, meta):
    """Write report.md, results.json and plots; return the check lines."""
    (out / "results.json").write_text(json.dumps({"meta": meta, "results": _rounded(results)}, separators=(",", ":")))
    md = ["# The reflective-marker paper's corridor experiments", "",
          f"Command: `{meta['command']}`  ",
          f"Date: {meta['date']}; {meta['runs']} runs per parameter set; seeds from {meta['seed']}; "
          f"{meta['seconds']:.0f} s on {meta['jobs']} worker(s).", "",
          f"World: `{meta['map']}` (12 m x 2 m, markers on the y = 0 wall), the robot driven along the "
          f"corridor's axis at {meta['speed']:g} m/s by its true pose (`hal/sim/corridor_sim.py`: 2 % per-run "
          "wheel-scale error, slip), the simulated S300 (541 beams, 2 cm range noise) with a usable range of "
          f"{meta['max_range']:g} m, so that the corridor's ends are out of range from its middle, which is "
          "what makes it featureless. Filter: `onboard/laser/scan_localizer.py` with "
          f"{meta['particles']} particles, 60 beams plus one per marker seen, updating after each 0.2 m "
          "(AMCL's update_min_d: one iteration).", "",
          "The paper gives no table, only that markers cut the error by about 10 cm (case 1), that r_c grows "
          "with each marker (case 2) and that the filter recovers only with a marker (case 3); those are the "
          "checks. p-values: Student's two-sample t-test against no markers (scipy.stats.ttest_ind).", ""]
    checks = []
    if "markers-gaussian" in results:
        lines, c = _gaussian(out, results["markers-gaussian"])
        md += lines
        checks += c
    if "markers-clusters" in results:
        lines, c = _clusters(out, results["markers-clusters"])
        md += lines
        checks += c
    if "markers-kidnap" in results:
        lines, c = _kidnap(out, results["markers-kidnap"])
        md += lines
        checks += c
    md += ["## Checks", "", *[f"- {c}" for c in checks], ""]
    (out / "report.md").write_text("\n".join(md))
    return checks


def _gaussian(out, res):
    none = np.array([r["mean"] for r in res["none"]]) * 100
    grid_keys = sorted((k for k in res if k != "none" and not k.endswith((" kld", " false"))), key=_set_order)
    extra = sorted((k for k in res if k.endswith((" kld", " false")) and k != "none kld"), key=_set_order)
    rows = ["## Case 1: Gaussian initial pose", "",
            "AMCL's initialisation: a cloud with AMCL's default covariance (0.5 m, 0.5 m, pi/12) around the "
            "operator's guess, itself off from the truth by a draw from that covariance. Error of the estimate "
            "per iteration; the mean is over the iterations of a run, then over runs (± the runs' sd). "
            "`kld`: KLD-sampling on (AMCL's kld_err 0.01, kld_z 0.99, at most the particles above). "
            f"`false`: {FALSE_REFLECTIONS:g} spurious reflective patch per scan on average (a glossy surface, "
            "a safety vest), 10 cm wide, somewhere the beams hit.", "",
            "| parameter set | mean error (cm) | p | final error (cm) | mean particles |", "|---|---:|---:|---:|---:|"]
    for key in ["none", "none kld"] + grid_keys + extra:
        if key not in res:
            continue
        means = np.array([r["mean"] for r in res[key]]) * 100
        final = np.array([r["final"] for r in res[key]]) * 100
        particles = np.mean([np.mean(r["particles"]) for r in res[key]])
        p = _pvalue(means, none) if key != "none" else float("nan")
        rows.append(f"| {key} | {means.mean():.1f} ± {_sd(means):.1f} | {_fmt_p(p)} | "
                    f"{final.mean():.1f} ± {_sd(final):.1f} | {particles:.0f} |")
    grid = {k: np.mean([r["mean"] for r in res[k]]) * 100 for k in grid_keys}
    best = min(grid, key=grid.get)
    gain = none.mean() - grid[best]
    rows += ["", f"Best parameter set: **{best}**, {grid[best]:.1f} cm against {none.mean():.1f} cm without "
             f"markers ({gain:.1f} cm less). The default set is {set_key(*DEFAULT_SET)}.", ""]
    by_sigma = {}
    for k in grid_keys:
        if k.startswith("product"):
            by_sigma.setdefault(k.split("sigma_b=")[1], []).append(grid[k])
    if any(len(v) > 1 for v in by_sigma.values()):
        same = max(np.ptp(v) for v in by_sigma.values())
        rows += ["With the product reading gamma is one factor per reflector beam, shared by every particle, "
                 "so it cancels in the normalised weights: across gamma the mean errors "
                 + ("are identical" if same == 0 else f"differ by at most {same:.2g} cm")
                 + " at each sigma_b. In the mixture reading gamma weighs a reflection on a marker against one "
                 "on a plain wall.", ""]
    false = {k.split()[0]: np.mean([r["mean"] for r in res[k]]) * 100 for k in extra if k.endswith(" false")}
    if false:
        rows += ["With spurious reflections: " + ", ".join(f"{c} {v:.1f} cm" for c, v in sorted(false.items()))
                 + ". Under the product a reflection that lands on no marker multiplies every particle that is "
                 "right by N(d_b; 0, sigma_b^2) with d_b metres, so one glossy surface outweighs the walls; "
                 "under the mixture it costs nothing a wrong particle does not pay too.", ""]
    rows += ["![case 1](gaussian.png)", ""]
    _gaussian_plot(out / "gaussian.png", res, best)
    return rows, [_check(f"case 1: markers cut the mean error by at least {MIN_GAIN_CM:g} cm", gain >= MIN_GAIN_CM,
                         f"{none.mean():.1f} -> {grid[best]:.1f} cm with {best}")]


def _set_order(key):
    """Parameter sets in the order combination, gamma, sigma_b (numerically), suffix."""
    parts = key.split()
    values = dict(p.split("=") for p in parts if "=" in p)
    return (parts[0], float(values.get("gamma", 0)), float(values.get("sigma_b", 0)), " ".join(parts[3:]))


def _clusters(out, res):
    rows = ["## Case 2: three clusters", "",
            "Three equal clusters (0.2 m, 0.1 rad): at the truth, at its mirror image through the corridor's "
            "centre (which walls alone cannot tell apart) and 3 m ahead. r_c = weight of the correct cluster / "
            "weight of the next, tracked as a mixture (see `run_clusters`: a plain filter's wrong clusters "
            "lose all their particles at the first marker, making r_c infinite). Reported: log10 r_c at the "
            "last iteration with k markers seen (mean ± sd over runs; iteration 0, before any scan, is r_c = 1).", "",
            "| markers seen | no markers: log10 r_c | markers: log10 r_c |", "|---:|---:|---:|"]
    table = {key: _rc_by_seen(res[key]) for key in ("none", "markers")}
    ks = sorted(set(table["none"]) | set(table["markers"]))
    for k in ks:
        cells = [f"{np.mean(table[key][k]):.3g} ± {_sd(np.asarray(table[key][k])):.2g}" if k in table[key] else "-"
                 for key in ("none", "markers")]
        rows.append(f"| {k} | {cells[0]} | {cells[1]} |")
    means = [np.mean(table["markers"][k]) for k in range(4) if k in table["markers"]]
    grows = len(means) == 4 and all(b > a for a, b in zip(means, means[1:]))
    flat = max(abs(np.mean(v)) for v in table["none"].values())
    rows += ["", f"Without markers |log10 r_c| stays within {flat:.2g}: the mirror image is as likely as the truth.",
             "", "![case 2](clusters.png)", ""]
    _clusters_plot(out / "clusters.png", res)
    detail = ", ".join(f"{k}: {m:.3g}" for k, m in enumerate(means))
    return rows, [_check("case 2: r_c grows with each marker seen (0, 1, 2, 3)", grows, f"log10 r_c {detail}")]


def _rc_by_seen(runs):
    out = {}
    for r in runs:
        rc, seen = np.asarray(r["log10_rc"]), np.asarray(r["seen"])
        for k in np.unique(seen):
            out.setdefault(int(k), []).append(float(rc[seen == k][-1]))
    return out


def _kidnap(out, res):
    rows = ["## Case 3: wrong initial estimate", "",
            "The cloud (0.2 m, 0.05 rad) starts 2 m behind the truth along the corridor and does not cover it; "
            "the robot drives 3 m past the markers at 6 and 7.5 m. Converged: final error under 30 cm. "
            "Recovery: augmented MCL plus reseeding from the reflections (`onboard/laser/scan_localizer.py`).", "",
            "| | converged | final error (cm) | particles injected / reseeded per run |", "|---|---:|---:|---:|"]
    counts = {}
    for key in ("none", "markers"):
        runs = res[key]
        counts[key] = sum(r["converged"] for r in runs)
        final = np.array([r["final"] for r in runs]) * 100
        rows.append(f"| {'no markers' if key == 'none' else 'markers'} | {counts[key]} / {len(runs)} | "
                    f"{final.mean():.1f} ± {_sd(final):.1f} | "
                    f"{np.mean([r['injected'] for r in runs]):.0f} / {np.mean([r['reseeded'] for r in runs]):.0f} |")
    rows += ["", "![case 3](kidnap.png)", ""]
    _kidnap_plot(out / "kidnap.png", res)
    n = len(res["markers"])
    return rows, [
        _check("case 3: with a marker the filter converges in at least 9 of 10 runs",
               counts["markers"] >= math.ceil(0.9 * n), f"{counts['markers']} / {n}"),
        _check("case 3: without markers in at most 1 of 10", counts["none"] <= math.floor(0.1 * len(res["none"])),
               f"{counts['none']} / {len(res['none'])}")]


def _mean_curve(runs, key):
    n = min(len(r[key]) for r in runs)
    return np.mean([r[key][:n] for r in runs], axis=0)


def _gaussian_plot(path, res, best):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    keys = ["none", best] + [k for k in (set_key(*DEFAULT_SET),) if k in res and k != best]
    for key in keys:
        ax.plot(_mean_curve(res[key], "position") * 100, label="no markers" if key == "none" else key)
    ax.set_xlabel("iteration (0.2 m each)")
    ax.set_ylabel("mean position error (cm)")
    ax.set_title("case 1: Gaussian initial pose")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


def _clusters_plot(path, res):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for key, label in (("none", "no markers"), ("markers", "markers")):
        ax.plot(_mean_curve(res[key], "log10_rc"), label=label)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("iteration (0.2 m each)")
    ax.set_ylabel("log10 r_c")
    ax.set_title("case 2: weight of the correct cluster over the next")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)


def _kidnap_plot(path, res):
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, (key, label) in zip(axes, (("none", "no markers"), ("markers", "markers"))):
        for r in res[key]:
            ax.plot(np.asarray(r["position"]) * 100, alpha=0.6)
        ax.set_title(f"case 3: {label}")
        ax.set_xlabel("iteration (0.2 m each)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("position error (cm)")
    _save(fig, path)
