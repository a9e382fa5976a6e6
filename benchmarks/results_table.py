"""The closed-loop results table (docs/results.md) from `wamkit eval` results dirs.

    .venv/bin/python benchmarks/results_table.py NAME=DIR[,DIR...] [NAME=...] [--out FILE]

Several dirs for one NAME pool its runs (e.g. training seeds); paired comparisons then pair
run i of one policy with run i of the other.

Each DIR holds a standard eval (``clean``, N episodes per task) and optionally a robustness
suite extending it (same dir). The table lists, per policy: clean success per task and overall
(all clean episodes, with a 95 % Wilson interval), each perturbation axis (levels pooled) and all
perturbed cells, with the episode counts; paired comparisons of every two policies over the
episodes both ran (exact McNemar test on the discordant pairs), and with ``--by-axis A,B`` the
same per perturbation axis and level, and (for policies with several runs) each run's success and
an exact permutation test over runs, the seed-to-seed spread the episode pairing leaves out; the
eval cost.
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

from scipy import stats


from wamkit.runtime.eval.perturb import AXES, Perturbation  # noqa: E402
from wamkit.runtime.eval.summary import load_episodes  # noqa: E402


def _rate(rows) -> str:
    if not rows:
        return "–"
    k = sum(r["success"] for r in rows)
    return f"{100 * k / len(rows):.0f} % ({k}/{len(rows)})"


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k/n (scipy's ``binomtest(...).proportion_ci``)."""
    if n == 0:
        return (0.0, 1.0)
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=2 * stats.norm.cdf(z) - 1, method="wilson")
    return (max(0.0, float(ci.low)), min(1.0, float(ci.high)))


def _rate_ci(rows) -> str:
    if not rows:
        return "–"
    k, n = sum(r["success"] for r in rows), len(rows)
    lo, hi = wilson(k, n)
    return f"{100 * k / n:.0f} % ({k}/{n}; {100 * lo:.0f}–{100 * hi:.0f})"


def mcnemar_p(b: int, c: int) -> float:
    """Two-sided exact McNemar test: discordant pairs b (A only) vs c (B only), i.e. a two-sided
    binomial test of b out of b + c at ½ (``scipy.stats.binomtest``)."""
    if b + c == 0:
        return 1.0
    return float(stats.binomtest(b, b + c, 0.5).pvalue)


def permutation_p(xa: list[float], xb: list[float]) -> float:
    """Two-sided exact permutation test of mean(xa) − mean(xb), runs (training seeds) as the unit:
    the share of all splits of the pooled runs into groups of len(xa) and len(xb) whose absolute
    mean difference is at least the observed one. With 3 runs against 3 there are 20 splits, so the
    smallest p it can give is 0.1. (Enumerated here: ``scipy.stats.permutation_test`` refuses a
    group of one run.)"""
    pooled, k = xa + xb, len(xa)
    obs = abs(sum(xa) / k - sum(xb) / len(xb))
    splits = list(itertools.combinations(range(len(pooled)), k))
    hits = 0
    for sel in splits:
        a = [pooled[i] for i in sel]
        b = [pooled[i] for i in range(len(pooled)) if i not in sel]
        hits += abs(sum(a) / k - sum(b) / len(b)) >= obs - 1e-12
    return hits / len(splits)


def per_run(rows: list[dict], keep) -> list[float]:
    """Success rate of each run (training seed) over the episodes ``keep`` selects."""
    runs = sorted({r["run"] for r in rows})
    out = []
    for i in runs:
        sel = [r for r in rows if r["run"] == i and keep(r)]
        out.append(sum(r["success"] for r in sel) / len(sel) if sel else float("nan"))
    return out


def per_seed(data: dict[str, list[dict]], pairs: list[tuple[str, str]]) -> list[str]:
    """Each run's clean and perturbed success, and for each pair of policies with ≥ 2 runs each a
    permutation test over runs: the seed-to-seed spread, which the paired episode test leaves out."""
    clean, pert = (lambda r: r["cell"] == "clean"), (lambda r: r["cell"] != "clean")
    multi = [n for n, rows in data.items() if len({r["run"] for r in rows}) > 1]
    if not multi:
        return []
    pc = lambda xs: " / ".join(f"{100 * x:.0f}" for x in xs)  # noqa: E731
    lines = ["", "### Per training seed (success % of each run)", "",
             "| policy | runs | clean | all perturbed | perturbed mean |", "|---|---|---|---|---|"]
    for n in multi:
        c, p = per_run(data[n], clean), per_run(data[n], pert)
        lines.append(f"| {n} | {len(c)} | {pc(c)} | {pc(p)} | {100 * sum(p) / len(p):.1f} |")
    tests = [(a, b) for a, b in pairs if a in multi and b in multi]
    if tests:
        lines += ["", "### Across training seeds (runs as the unit; exact permutation test)", "",
                  "| A | B | runs | clean A − B (points) | p | perturbed A − B (points) | p |", "|---|---|---|---|---|---|---|"]
        for a, b in tests:
            cells = []
            for keep in (clean, pert):
                xa, xb = per_run(data[a], keep), per_run(data[b], keep)
                cells += [f"{100 * (sum(xa) / len(xa) - sum(xb) / len(xb)):+.1f}", f"{permutation_p(xa, xb):.2f}"]
            lines.append(f"| {a} | {b} | {len(xa)} vs {len(xb)} | " + " | ".join(cells) + " |")
    return lines


def episodes(d: Path) -> list[dict]:
    """A ``wamkit eval`` results dir, or a committed unit of ``benchmarks/results/`` (``episodes.jsonl``)."""
    f = Path(d) / "episodes.jsonl"
    if f.is_file():
        return [json.loads(line) for line in f.read_text().splitlines() if line.strip()]
    return load_episodes(d)


def load(dirs: list[Path]) -> list[dict]:
    """Episodes of one policy from one or more results dirs (e.g. training seeds); ``run`` = dir index."""
    return [{**r, "run": i} for i, d in enumerate(dirs) for r in episodes(d)]


def _paired(ra: list[dict], rb: list[dict], keep=lambda r: True) -> tuple[int, int, int]:
    """(episodes both ran, A-only successes, B-only successes) over the episodes ``keep`` selects."""
    ka = {(r["run"], r["cell"], r["task"], r["episode"]): r["success"] for r in ra if keep(r)}
    kb = {(r["run"], r["cell"], r["task"], r["episode"]): r["success"] for r in rb if keep(r)}
    both = sorted(set(ka) & set(kb))
    return len(both), sum(ka[k] and not kb[k] for k in both), sum(kb[k] and not ka[k] for k in both)


def per_axis(data: dict[str, list[dict]], a: str, b: str) -> list[str]:
    """Paired comparison of ``a`` and ``b`` in the clean scene, on each perturbation axis and level."""
    lines = ["", f"### Paired by axis: {a} vs {b}", "",
             f"| episodes of | pairs | {a} only | {b} only | exact McNemar p |", "|---|---|---|---|---|"]
    axis = lambda r: Perturbation.parse(r["cell"]).axis  # noqa: E731
    level = lambda r: Perturbation.parse(r["cell"]).level  # noqa: E731
    groups = [("clean", lambda r: r["cell"] == "clean")]
    groups += [(x.replace("_", " "), lambda r, x=x: r["cell"] != "clean" and axis(r) == x) for x in AXES]
    levels = sorted({level(r) for r in data[a] if r["cell"] != "clean"})
    groups += [(f"level {lv}", lambda r, lv=lv: r["cell"] != "clean" and level(r) == lv) for lv in levels]
    groups += [("all perturbed", lambda r: r["cell"] != "clean")]
    for name, keep in groups:
        n, x, y = _paired(data[a], data[b], keep)
        if n:
            lines.append(f"| {name} | {n} | {x} | {y} | {mcnemar_p(x, y):.3f} |")
    return lines


def table(named: dict[str, list[Path]], by_axis: list[tuple[str, str]] = ()) -> str:
    data = {n: load(d) for n, d in named.items()}
    tasks = sorted({r["task"] for rows in data.values() for r in rows if r["cell"] == "clean"})
    lines = ["### Clean scene", "",
             "| policy | " + " | ".join(t.removesuffix("-v3") for t in tasks) + " | all |",
             "|---" * (len(tasks) + 2) + "|"]
    for n, rows in data.items():
        clean = [r for r in rows if r["cell"] == "clean"]
        lines.append(f"| {n} | " + " | ".join(_rate([r for r in clean if r["task"] == t]) for t in tasks)
                     + f" | {_rate_ci(clean)} |")
    axes = [a for a in AXES if any(Perturbation.parse(r["cell"]).axis == a for rows in data.values() for r in rows)]
    if axes:
        lines += ["", "### Robustness (levels pooled; clean = the same episode seeds unperturbed)", "",
                  "| policy | clean | " + " | ".join(a.replace("_", " ") for a in axes) + " | all perturbed |",
                  "|---" * (len(axes) + 3) + "|"]
        for n, rows in data.items():
            pert = [r for r in rows if r["cell"] != "clean"]
            if not pert:
                continue
            k = max(r["episode"] for r in pert) + 1
            clean = [r for r in rows if r["cell"] == "clean" and r["episode"] < k]
            cells = [_rate([r for r in pert if Perturbation.parse(r["cell"]).axis == a]) for a in axes]
            lines.append(f"| {n} | {_rate(clean)} | " + " | ".join(cells) + f" | {_rate_ci(pert)} |")
        levels = sorted({Perturbation.parse(r["cell"]).level for rows in data.values() for r in rows} - {0})
        lines += ["", "### Robustness by level (all axes pooled)", "",
                  "| policy | " + " | ".join(f"level {lv}" for lv in levels) + " |", "|---" * (len(levels) + 1) + "|"]
        for n, rows in data.items():
            lines.append(f"| {n} | " + " | ".join(
                _rate([r for r in rows if Perturbation.parse(r["cell"]).level == lv]) for lv in levels) + " |")
    lines += ["", "### Paired comparisons (the same episodes: cell, task, seed)", "",
              "| A | B | episodes | A only | B only | exact McNemar p |", "|---|---|---|---|---|---|"]
    for (na, ra), (nb, rb) in itertools.combinations(data.items(), 2):
        n, b, c = _paired(ra, rb)
        lines.append(f"| {na} | {nb} | {n} | {b} | {c} | {mcnemar_p(b, c):.3f} |")
    for a, b in by_axis:
        lines += per_axis(data, a, b)
    lines += per_seed(data, list(by_axis))
    lines += ["", "### Eval cost", "", "| policy | episodes | mean steps | mean act ms | mean replan ms |",
              "|---|---|---|---|---|"]
    for n, rows in data.items():
        steps = sum(r["steps"] for r in rows) / max(1, len(rows))
        act = sum(r["latency_ms"]["act_mean"] for r in rows) / max(1, len(rows))
        rp = [r["latency_ms"]["replan_mean"] for r in rows if r["latency_ms"].get("replan_mean")]
        lines.append(f"| {n} | {len(rows)} | {steps:.0f} | {act:.1f} | "
                     f"{(sum(rp) / len(rp)) if rp else float('nan'):.1f} |")
    return "\n".join(lines) + "\n"


def chart(named: dict[str, list[Path]], path: Path) -> None:
    """Grouped bars: success on the clean subset and per axis (levels pooled), one bar per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    data = {n: load(d) for n, d in named.items()}
    axes = [a for a in AXES if any(Perturbation.parse(r["cell"]).axis == a for rows in data.values() for r in rows)]
    groups = ["clean"] + axes
    fig, ax = plt.subplots(figsize=(1.4 * len(groups) + 2, 3.8))
    width = 0.8 / len(data)
    for i, (n, rows) in enumerate(data.items()):
        pert = [r for r in rows if r["cell"] != "clean"]
        k = max((r["episode"] for r in pert), default=-1) + 1
        vals = []
        for g in groups:
            sel = ([r for r in rows if r["cell"] == "clean" and r["episode"] < k] if g == "clean"
                   else [r for r in pert if Perturbation.parse(r["cell"]).axis == g])
            vals.append(100 * sum(r["success"] for r in sel) / len(sel) if sel else 0)
        ax.bar(np.arange(len(groups)) + (i - (len(data) - 1) / 2) * width, vals, width, label=n)
    ax.set_xticks(np.arange(len(groups)), [g.replace("_", " ") for g in groups], rotation=15)
    ax.set_ylabel("success %")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=len(data), loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)
    ax.set_title("Meta-World demo tasks: clean vs each perturbation axis (levels 1 and 3 pooled)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("dirs", nargs="+", metavar="NAME=DIR")
    ap.add_argument("--out")
    ap.add_argument("--png", help="also draw the grouped bar chart here")
    ap.add_argument("--by-axis", action="append", default=[], metavar="A,B",
                    help="also pair policies A and B per perturbation axis and level (repeatable)")
    args = ap.parse_args()
    named = dict(s.split("=", 1) for s in args.dirs)
    pairs = [tuple(p.split(",", 1)) for p in args.by_axis]
    unknown = [x for p in pairs for x in p if x not in named]
    if unknown or any(len(p) != 2 for p in pairs):
        ap.error(f"--by-axis takes A,B of the NAMEs given ({', '.join(named)}); got {args.by_axis}")
    text = table({n: [Path(x) for x in d.split(",")] for n, d in named.items()}, pairs)
    if args.out:
        Path(args.out).write_text(text)
    if args.png:
        chart({n: [Path(x) for x in d.split(",")] for n, d in named.items()}, Path(args.png))
    print(text)
