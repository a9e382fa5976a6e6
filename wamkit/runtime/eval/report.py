"""``wamkit report EVAL_DIR``: one self-contained HTML page of an evaluation folder.

The page holds, with nothing fetched from elsewhere (the plot is inline SVG, the videos are
``data:`` URIs of the folder's H.264 MP4s):

* the success table per cell (clean, ``<axis>-<level>``) × task, and per axis × level;
* the per-axis / per-level plot (:func:`~wamkit.runtime.eval.summary.plot_robustness`'s bars);
* every recorded episode video (``videos/<cell>__<task>__<k>.mp4``), grouped by task and then by
  cell, each with its outcome (success or failure, steps) from its episode record.

Everything comes from the folder itself (``episodes/`` and ``videos/``), so a folder filled by
several ``wamkit eval`` runs (clean, then ``--suite robustness``) reports all of them.
"""

from __future__ import annotations

import base64
import html
import io
import os
from pathlib import Path
from typing import Any

from wamkit.runtime.eval.perturb import Perturbation
from wamkit.runtime.eval.spec import EvalSpec
from wamkit.runtime.eval.summary import _levels, _pct, load_episodes, robustness_figure, summarize

MAX_VIDEO_MB = 200
"""Videos beyond this many MB in total are listed but not embedded (the page would not open)."""

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
.videos { display: flex; flex-wrap: wrap; gap: 0.8em; }
figure { margin: 0; }
figcaption { font-size: 0.85em; }
.ok { color: #176e2b; font-weight: 600; }
.fail { color: #a11; font-weight: 600; }
"""


class ReportError(ValueError):
    """An evaluation folder the report cannot read; the message says what is missing where."""


def _video_name(name: str) -> tuple[str, str, int] | None:
    """``<cell>__<task>__<k>.mp4`` → (cell, task, k); None for another name (a cell that is not
    ``clean`` or ``<axis>-<level>``, an index that is not a number)."""
    parts = name.removesuffix(".mp4").split("__")
    if len(parts) != 3 or not parts[2].isdecimal():
        return None
    try:
        Perturbation.parse(parts[0])
    except ValueError:
        return None
    return parts[0], parts[1], int(parts[2])


def _plot_svg(s: dict[str, Any]) -> str:
    """The robustness bars as inline SVG (empty without perturbed cells)."""
    if not s["axes"]:
        return ""
    import matplotlib.pyplot as plt

    fig = robustness_figure(s)
    buf = io.StringIO()
    fig.savefig(buf, format="svg")
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]


def _tables(s: dict[str, Any], tasks: list[str]) -> list[str]:
    esc = html.escape
    out = ["<h2>Success per cell and task</h2>", "<table id='cells'><tr><th>cell</th>"
           + "".join(f"<th>{esc(t)}</th>" for t in tasks) + "<th>all</th><th>episodes</th></tr>"]
    for cell, v in s["cells"].items():
        if not v["episodes"]:
            continue
        out.append(f"<tr><td>{esc(cell)}</td>" + "".join(
            f"<td>{_pct(v['per_task'][t]['success'])}</td>" for t in tasks)
            + f"<td>{_pct(v['success'])}</td><td>{v['episodes']}</td></tr>")
    out.append("</table>")
    if s["axes"]:
        levels = _levels(s)
        out += ["<h2>Success per perturbation axis and level</h2>", "<table id='axes'><tr><th>axis</th>"
                + "".join(f"<th>level {lv}</th>" for lv in levels) + "<th>all</th></tr>"]
        for axis, v in s["axes"].items():
            out.append(f"<tr><td>{esc(axis)}</td>" + "".join(
                f"<td>{_pct(v['levels'].get(str(lv)))}</td>" for lv in levels) + f"<td>{_pct(v['success'])}</td></tr>")
        out.append("</table>")
    return out


def _videos(folder: Path, rows: list[dict[str, Any]]) -> tuple[list[str], int]:
    """The video section and the number of videos embedded."""
    esc = html.escape
    by_key = {(r["cell"], r["task"].replace("/", "-"), r["episode"]): r for r in rows}
    names = {r["task"].replace("/", "-"): r["task"] for r in rows}  # video names hold LIBERO's "/" as "-"
    found: dict[str, dict[str, list[tuple[int, Path, dict | None]]]] = {}
    for p in sorted((folder / "videos").glob("*.mp4")) if (folder / "videos").is_dir() else []:
        parsed = _video_name(p.name)
        if parsed is None:
            continue
        cell, task, k = parsed
        found.setdefault(task, {}).setdefault(cell, []).append((k, p, by_key.get((cell, task, k))))
    if not found:
        return ["<h2>Episode videos</h2><p>No videos in this folder (<code>wamkit eval --videos N</code> records "
                "the first N episodes of each cell and task).</p>"], 0
    out, budget, embedded = ["<h2>Episode videos</h2>"], MAX_VIDEO_MB * 2**20, 0
    order = lambda c: (c != "clean", Perturbation.parse(c).axis, Perturbation.parse(c).level)  # noqa: E731
    for task in sorted(found):
        out.append(f"<h3>{esc(names.get(task, task))}</h3>")
        for cell in sorted(found[task], key=order):
            out.append(f"<h4>{esc(cell)}</h4><div class='videos'>")
            for k, p, rec in sorted(found[task][cell]):
                if rec is None:
                    verdict = "<span>no episode record</span>"
                else:
                    verdict = (f"<span class='{'ok' if rec['success'] else 'fail'}'>"
                               f"{'success' if rec['success'] else 'failure'}</span>, {int(rec['steps'])} steps")
                size = p.stat().st_size
                if size <= budget:
                    budget -= size
                    embedded += 1
                    data = base64.b64encode(p.read_bytes()).decode()
                    media = (f"<video controls muted loop playsinline preload='metadata' data-episode='{k}' "
                             f"src='data:video/mp4;base64,{data}'></video>")
                else:
                    media = f"<p>{esc(p.name)}: not embedded (over {MAX_VIDEO_MB} MB of videos)</p>"
                out.append(f"<figure>{media}<figcaption>episode {k}: {verdict}</figcaption></figure>")
            out.append("</div>")
    return out, embedded


def write_report(folder: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> tuple[Path, dict]:
    """Write the report of evaluation ``folder`` to ``out`` (default ``<folder>/report.html``);
    returns the path and ``{"episodes", "cells", "videos"}`` (videos embedded)."""
    folder = Path(folder)
    if not (folder / "episodes").is_dir():
        raise ReportError(f"{folder}: not an evaluation folder (no episodes/; `wamkit eval --out DIR` writes one)")
    try:
        rows = load_episodes(folder)
    except ValueError as exc:  # a torn record (JSONDecodeError)
        raise ReportError(f"{folder}/episodes: a record is not JSON ({exc})") from None
    missing = [r for r in rows if not {"cell", "task", "episode", "success", "steps"} <= set(r)]
    if missing:
        raise ReportError(f"{folder}/episodes: a record lacks cell, task, episode, success or steps: {missing[0]}")
    if not rows:
        raise ReportError(f"{folder}/episodes: no episode records yet")
    tasks = sorted({r["task"] for r in rows})
    cells = sorted({r["cell"] for r in rows}, key=lambda c: (c != "clean", c))
    spec = EvalSpec(tasks=tuple(tasks), cells=tuple(cells), episodes=max(r["episode"] for r in rows) + 1)
    s = summarize(folder, spec)
    body = [f"<h1>{html.escape(folder.resolve().name)}: {len(rows)} episodes</h1>",
            f"<p>clean {_pct(s['clean'])}" + (f", perturbed {_pct(s['perturbed'])}" if s["axes"] else "") + "</p>"]
    body += _tables(s, tasks)
    if svg := _plot_svg(s):
        body += ["<h2>Robustness</h2>", f"<div id='plot'>{svg}</div>"]
    videos, embedded = _videos(folder, rows)
    body += videos
    page = ("<!DOCTYPE html><html><head><meta charset='utf-8'>"
            f"<title>{html.escape(folder.resolve().name)} — wamkit report</title><style>{STYLE}</style></head>"
            f"<body>{''.join(body)}</body></html>\n")
    out = Path(out) if out is not None else folder / "report.html"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, out)
    return out, {"episodes": len(rows), "cells": len(cells), "videos": embedded}
