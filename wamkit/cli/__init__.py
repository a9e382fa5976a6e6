"""The ``wamkit`` command: one console script, verbs contributed by plugins.

Built-in verbs live in :mod:`wamkit.cli.commands` and register through the same
``register_commands`` hook as any plugin's. Exit codes (:data:`EXIT_MEANINGS`): 0 ok, 1 failure, 2 invalid
config or usage, 3 broken plugin, 4 stopped after a checkpoint.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from typing import Any, Callable, Sequence

EXIT_OK, EXIT_FAIL, EXIT_USAGE, EXIT_PLUGIN, EXIT_STOPPED = 0, 1, 2, 3, 4
"""Exit statuses: success; a run that failed; bad input (config, arguments, a folder in use);
a plugin's fault; stopped by SIGTERM/SIGINT after writing a checkpoint (``--resume`` continues)."""

EXIT_MEANINGS: dict[int, str] = {
    EXIT_OK: "ok",
    EXIT_FAIL: "failure (e.g. `train --resume`, which needs the training loop; `plugins` with a disabled plugin), or "
               "a file or folder the system refuses (disk full, not a folder, no permission): one line naming it; a "
               "checkpoint that cannot be written leaves the last good one in place",
    EXIT_USAGE: "invalid config or usage (config errors, mask rule errors, argparse errors, no verb), or a run / "
                "results folder that another live process writes",
    EXIT_PLUGIN: "broken plugin (`wamkit: plugin error: ...`) or an error raised inside a plugin's component",
    EXIT_STOPPED: "`train` stopped by SIGTERM or SIGINT after writing a checkpoint (`--resume` continues exactly)",
}
"""What each exit status means (docs/architecture.md's table is generated from it)."""


@dataclass
class Command:
    """A CLI verb: ``wamkit <name> ...``."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def add_config_args(p: argparse.ArgumentParser, preset_required: bool = False) -> None:
    """``--preset``, ``--config`` and ``--set``: the config precedence chain."""
    p.add_argument("--preset", required=preset_required, help="registered preset name (see `wamkit presets list`)")
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="YAML overlay applied after the preset (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", dest="sets",
                   help="override one value, e.g. --set train.lr=3e-4 (repeatable, applied last)")


def count(minimum: int = 1, maximum: int | None = None):
    """An argparse ``type`` for a whole number in [``minimum``, ``maximum``] (a clear usage error otherwise)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is below {minimum}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"{value} is above {maximum}")
        return value

    return parse


def real(minimum: float, maximum: float):
    """An argparse ``type`` for a finite number in [``minimum``, ``maximum``]."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not minimum <= value <= maximum:  # NaN fails too
            raise argparse.ArgumentTypeError(f"{text} is not in [{minimum:g}, {maximum:g}]")
        return value

    return parse


def config_from_args(args: argparse.Namespace) -> Any:
    """The resolved config of ``--preset`` / ``--config`` / ``--set``, with the ``data`` fields
    left unset taken from the named dataset (:func:`wamkit.core.plan.follow_datasets`)."""
    from wamkit.core.config.presets import resolve
    from wamkit.core.plan import follow_datasets

    return follow_datasets(resolve(args.preset, args.config, args.sets))


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no traceback
        self.print_usage(sys.stderr)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def _refuse_repeats(parser: argparse.ArgumentParser, args: argparse.Namespace, argv: list[str]) -> None:
    """A single-valued option given twice is a usage error (argparse keeps the last silently);
    options meant to repeat (``--set``, ``--config``: appended) may. The options are those of the
    command and of every sub-command chosen under it (``wamkit data inspect ...``)."""
    chain, p = [], parser
    while True:
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        name = getattr(args, subs[0].dest, None) if subs else None
        if name not in (subs[0].choices if subs else {}):
            break
        p = subs[0].choices[name]
        chain.append(p)
    once = {opt: a for sp in chain for a in sp._actions
            if not isinstance(a, (argparse._AppendAction, argparse._HelpAction)) for opt in a.option_strings}
    tokens = argv[:argv.index("--")] if "--" in argv else argv
    seen: dict[str, str] = {}
    for tok in tokens:
        opt = tok.split("=", 1)[0]
        action = once.get(opt)
        if action is None:
            continue
        if action.dest in seen:
            p.error(f"{opt} given twice (as {seen[action.dest]} and {opt}); give it once")
        seen[action.dest] = opt


def build_parser(commands: Sequence[Command]) -> argparse.ArgumentParser:
    from wamkit import __version__

    parser = _Parser(prog="wamkit", description="World Action Models: train, evaluate, inspect.")
    parser.add_argument("--version", action="version", version=f"wamkit {__version__}")
    parser.add_argument("--debug", action="store_true", help="full tracebacks for errors inside plugins")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for cmd in sorted(commands, key=lambda c: c.name):
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from wamkit.core.registry import PluginError, registry

    try:
        reg = registry()
    except PluginError as exc:
        print(f"wamkit: plugin error: {exc}", file=sys.stderr)
        return EXIT_PLUGIN
    parser = build_parser([e.obj for e in reg.entries("command")])
    args = parser.parse_args(argv)
    _refuse_repeats(parser, args, list(sys.argv[1:] if argv is None else argv))
    if args.command != "plugins":
        for msg in reg.broken().values():
            print(f"wamkit: warning: disabled: {msg} (see `wamkit plugins`)", file=sys.stderr)
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args._run(args) or 0)
    except Exception as exc:
        from wamkit.cli.faults import plugin_fault

        if args.debug:
            raise
        fault = plugin_fault(exc, reg, args)
        if fault is None:
            return _known_error(args, exc)
        print(fault, file=sys.stderr)
        return EXIT_PLUGIN


def _known_error(args: argparse.Namespace, exc: Exception) -> int:
    """One line and an exit status for the errors wamkit raises on bad input; others propagate."""
    from wamkit.core.config.presets import ConfigError
    from wamkit.core.masks import MaskRuleError
    from wamkit.core.registry import PluginError, UnknownComponent

    if isinstance(exc, ConfigError):
        for line in exc.lines:
            print(line, file=sys.stderr)
        return EXIT_USAGE
    if isinstance(exc, (MaskRuleError, ValueError, UnknownComponent)):
        print(f"wamkit {args.command}: {_message(exc)}", file=sys.stderr)
        return EXIT_USAGE
    if isinstance(exc, OSError):  # a file or folder the run needs and the system refuses
        where = f": {exc.filename}" if exc.filename else ""
        print(f"wamkit {args.command}: {exc.strerror or exc}{where} (wamkit --debug {args.command} ... shows "
              f"the traceback)", file=sys.stderr)
        return EXIT_FAIL
    if isinstance(exc, PluginError):
        print(f"wamkit: plugin error: {exc}", file=sys.stderr)
        return EXIT_PLUGIN
    raise exc


def _message(exc: BaseException) -> str:
    """The error's own message; for one a DataLoader worker re-raised here (its message is the
    worker's traceback), the original error line."""
    from wamkit.cli.faults import worker_error_line

    last = worker_error_line(exc)
    if last is None:
        return str(exc)
    name = type(exc).__name__
    return last.split(f"{name}: ", 1)[1] + " (in a data-loader worker)" if f"{name}: " in last else last


def entry() -> None:
    """The ``wamkit`` console script (``pyproject.toml``): the thread policy's OpenMP spin bound
    first, before anything imports torch (libgomp reads its settings once, when it loads)."""
    from wamkit.runtime.threads import bound_spinning

    bound_spinning()
    raise SystemExit(main())
