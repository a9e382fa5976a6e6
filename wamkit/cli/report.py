"""Built-in CLI verb ``wamkit report EVAL_DIR``: an evaluation folder as one self-contained HTML
page (success tables, the robustness plot, the episode videos with their outcomes;
:mod:`wamkit.runtime.eval.report`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from wamkit.cli import EXIT_OK, EXIT_USAGE, Command
from wamkit.core.hookspecs import hookimpl


def _report_args(p: argparse.ArgumentParser) -> None:
    p.description = ("Write one self-contained HTML page of an evaluation folder (`wamkit eval --out DIR`): success per "
                     "cell and task, per perturbation axis and level, the robustness plot, and every recorded episode "
                     "video grouped by task and perturbation with its outcome. Open it in any browser; nothing is "
                     "fetched from elsewhere.")
    p.add_argument("eval_dir", type=Path, metavar="EVAL_DIR", help="an evaluation folder (holds episodes/)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE", help="the page to write (default: EVAL_DIR/report.html)")


def _report_run(args: argparse.Namespace) -> int:
    from wamkit.runtime.eval.report import ReportError, write_report

    try:
        out, n = write_report(args.eval_dir, args.out)
    except ReportError as exc:
        print(f"wamkit report: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"wrote {out} ({n['episodes']} episodes in {n['cells']} cells, {n['videos']} videos)")
    return EXIT_OK


@hookimpl
def register_commands(register):
    register(Command("report", "an evaluation folder as one self-contained HTML page (tables, plot, videos)",
                     _report_args, _report_run))
