"""Loss curves of a run as a PNG (``wamkit plot runs/<name>``)."""

from __future__ import annotations

import json
from pathlib import Path


def read_metrics(run: Path) -> list[dict]:
    path = Path(run) / "metrics.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{run}: no metrics.jsonl (has this run trained a step?)")
    lines = path.read_text().splitlines()
    latest: dict[int, dict] = {}
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            r = json.loads(line)
            step = int(r["step"])
        except (ValueError, KeyError, TypeError):
            if n == len(lines):  # a process killed mid-write tears the last line: the rows before it stand
                continue
            raise ValueError(f"{path}: line {n} is not a metrics row (JSON with a 'step'): {line[:80]!r}") from None
        latest[step] = r  # a resumed run rewrites steps after its checkpoint: keep the last value
    return [latest[s] for s in sorted(latest)]


def plot_run(run: Path, out: Path | None = None, smooth: int = 10) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(run)
    keys = ["loss"] + sorted({k for r in rows for k in r if k.startswith("loss/")})
    fig, axes = plt.subplots(1, len(keys), figsize=(3.6 * len(keys), 3.2), squeeze=False)
    steps = [r["step"] for r in rows]
    for ax, key in zip(axes[0], keys):
        vals = [r.get(key, float("nan")) for r in rows]
        ax.plot(steps, vals, lw=0.6, alpha=0.4, color="C0")
        if len(vals) >= smooth:
            avg = [sum(vals[max(0, i - smooth + 1):i + 1]) / len(vals[max(0, i - smooth + 1):i + 1])
                   for i in range(len(vals))]
            ax.plot(steps, avg, lw=1.5, color="C0")
        ax.set_title(key, fontsize=10)
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    fig.suptitle(Path(run).name, fontsize=10)
    fig.tight_layout()
    out = Path(out or Path(run) / "loss.png")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
