"""Reading an evaluation's results folder back: per-episode rows, the summary (success per task,
cell, axis and level), its Markdown table and the robustness plot."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from wamkit.runtime.eval.perturb import Perturbation
from wamkit.runtime.eval.spec import EvalSpec


def load_episodes(out: Path) -> list[dict[str, Any]]:
    root = Path(out) / "episodes"  # <cell>/<task>/<k>.json; a task may be a path (LIBERO's <suite>/<id>)
    return [json.loads(p.read_text()) for p in sorted(root.glob("*/**/*.json"))]


def _rate(rows: list[dict]) -> float | None:
    return round(sum(r["success"] for r in rows) / len(rows), 4) if rows else None


def summarize(out: Path, spec: EvalSpec) -> dict[str, Any]:
    rows = [r for r in load_episodes(out) if r["cell"] in spec.cells and r["task"] in spec.tasks
            and r["episode"] in spec.indices]
    cells: dict[str, Any] = {}
    for cell in spec.cells:
        sel = [r for r in rows if r["cell"] == cell]
        cells[cell] = {
            "success": _rate(sel), "episodes": len(sel),
            "per_task": {t: {"success": _rate([r for r in sel if r["task"] == t]),
                             "episodes": sum(r["task"] == t for r in sel)} for t in spec.tasks},
            "mean_steps": round(float(np.mean([r["steps"] for r in sel])), 1) if sel else None,
        }
        rewards = [r["max_reward"] for r in sel if "max_reward" in r]
        if rewards:  # envs with a dense reward: the mean of each episode's best (lerobot's avg_max_reward)
            cells[cell]["max_reward"] = round(float(np.mean(rewards)), 4)
    axes: dict[str, Any] = {}
    for cell, v in cells.items():
        p = Perturbation.parse(cell)
        if p.axis != "none":
            a = axes.setdefault(p.axis, {"levels": {}, "rows": []})
            a["levels"][str(p.level)] = v["success"]
            a["rows"] += [r for r in rows if r["cell"] == cell]
    axes = {k: {"levels": v["levels"], "success": _rate(v["rows"])} for k, v in axes.items()}
    perturbed = [r for r in rows if r["cell"] != "clean"]
    lat = [r["latency_ms"]["replan_mean"] for r in rows if r.get("latency_ms", {}).get("replan_mean") is not None]
    act = [r["latency_ms"]["act_mean"] for r in rows if "act_mean" in r.get("latency_ms", {})]  # lerobot-eval's have none
    return {"out": str(out), "episodes": len(rows), "cells": cells, "axes": axes,
            "clean": cells.get("clean", {}).get("success"), "perturbed": _rate(perturbed),
            "latency_ms": {"replan_mean": round(float(np.mean(lat)), 2) if lat else None,
                           "act_mean": round(float(np.mean(act)), 2) if act else None}}


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def summary_markdown(s: dict[str, Any]) -> str:
    cells = s["cells"]
    tasks = list(next(iter(cells.values()))["per_task"]) if cells else []
    lines = ["| cell | " + " | ".join(t.removesuffix("-v3") for t in tasks) + " | all | episodes |",
             "|---" * (len(tasks) + 3) + "|"]
    for cell, v in cells.items():
        lines.append(f"| {cell} | " + " | ".join(_pct(v["per_task"][t]["success"]) for t in tasks)
                     + f" | {_pct(v['success'])} | {v['episodes']} |")
    if s["axes"]:
        levels = _levels(s)
        lines += ["", "| axis | " + " | ".join(f"level {lv}" for lv in levels) + " | all |",
                  "|---" * (len(levels) + 2) + "|"]
        for axis, v in s["axes"].items():
            lines.append(f"| {axis} | " + " | ".join(_pct(v["levels"].get(str(lv))) for lv in levels)
                         + f" | {_pct(v['success'])} |")
        lines.append(f"\nclean {_pct(s['clean'])}, perturbed (all axes) {_pct(s['perturbed'])}")
    rewards = {c: v["max_reward"] for c, v in cells.items() if "max_reward" in v}
    if rewards:
        lines.append("\nmean max reward per episode: " + ", ".join(f"{c} {r:.3f}" for c, r in rewards.items()))
    lat = s["latency_ms"]
    shown = [f"mean {what} {lat[k]} ms" for k, what in (("replan_mean", "replan latency"), ("act_mean", "per-step act"))
             if lat.get(k) is not None]  # a lerobot peer has no separate replan
    lines.append(f"\n{s['episodes']} episodes" + (f"; {', '.join(shown)}" if shown else ""))
    return "\n".join(lines) + "\n"


def _levels(s: dict[str, Any]) -> list[int]:
    """The perturbation levels present in a summary, ascending."""
    return sorted({int(lv) for v in s["axes"].values() for lv in v["levels"]})


def robustness_figure(s: dict[str, Any]):
    """A matplotlib figure of a summary's success per perturbation axis and level (clean dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = list(s["axes"])
    levels = _levels(s)
    fig, ax = plt.subplots(figsize=(1.3 * len(axes) + 2.5, 3.2))
    width = 0.8 / max(1, len(levels))
    for i, lv in enumerate(levels):
        vals = [100 * (s["axes"][a]["levels"].get(str(lv)) or 0) for a in axes]
        ax.bar(np.arange(len(axes)) + (i - (len(levels) - 1) / 2) * width, vals, width, label=f"level {lv}")
    if s.get("clean") is not None:
        ax.axhline(100 * s["clean"], color="k", ls="--", lw=1, label="clean")
    ax.set_xticks(np.arange(len(axes)), [a.replace("_", " ") for a in axes], rotation=20)
    ax.set_ylabel("success %")
    ax.set_title(f"{Path(s['out']).name}: success per perturbation axis ({s['episodes']} episodes)", fontsize=9)
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    return fig


def plot_robustness(s: dict[str, Any], path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig = robustness_figure(s)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)
    return path
