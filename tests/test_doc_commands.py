"""Every command the README and the guides show is run here, so the docs cannot drift from the code.

* A **transcript** (``$ wamkit ...`` followed by its output) is run and its output compared line
  by line (trailing spaces aside; a ``...`` line stands for any number of lines).
* A **command line** in a shell block is run when it is quick (``presets``, ``check``, ``masks``,
  ``tokens``, ``plugins``, ``info``) and must exit 0. Long verbs (``train``, ``eval``, ``imagine``,
  ``codec``) are parsed by the real CLI parser and their config resolved and planned; their
  behaviour is the subject of test_train / test_eval / test_world_model.
* Other commands name things that must exist: a ``make`` target, a script, a plugin folder, the
  module of a ``python -m`` line.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", "docs/architecture.md", "docs/evaluation.md", "docs/plugin-guide.md", "docs/hooks.md",
        "docs/results.md", "docs/lerobot.md", "docs/lerobot-env.md", "docs/libero.md", "plugins/wamkit-depth/README.md",
        "benchmarks/README.md"]
QUICK = {"presets", "check", "masks", "tokens", "plugins", "info"}  # tokens: the guide's example verb (test plugin)
LONG = {"train", "eval", "imagine", "codec", "data", "export", "report"}
PLACEHOLDERS = ("path/to/", "RUN", "DIR")


WORKED = "<!-- worked example:"
"""A block right after this comment is run in order by the test the comment names (on real data)."""


def _blocks(text: str):
    for m in re.finditer(r"^```[^\n]*\n(.*?)^```", text, re.S | re.M):
        before = text[:m.start()].rstrip().splitlines()
        if not (before and before[-1].startswith(WORKED)):
            yield m.group(1).splitlines()


def worked_example(doc: str, runner: int | str = 0) -> list[str]:
    """The command lines of a worked-example block of ``doc``: the ``runner``-th, or the one whose
    comment names ``runner`` (the test file that runs it)."""
    text = (ROOT / doc).read_text()
    found = []
    for m in re.finditer(r"^```[^\n]*\n(.*?)^```", text, re.S | re.M):
        comment = text[:m.start()].rstrip().splitlines()[-1:]
        if comment and comment[0].startswith(WORKED):
            found.append((comment[0], m.group(1).splitlines()))
    if isinstance(runner, str):
        blocks = [lines for comment, lines in found if f"run by {runner} " in comment or f"run in order by {runner} " in comment]
        assert len(blocks) == 1, (f"{doc}: {len(blocks)} worked examples name {runner}; their comments: "
                                  f"{[c for c, _ in found]}")
        return _command_lines(blocks[0])
    return _command_lines(found[runner][1])


def override(argv: list[str], extra: list[str], repeatable: tuple[str, ...] = ("--set", "--config")) -> list[str]:
    """``argv`` with ``extra``'s options replacing the same options' values (the CLI refuses a
    single-valued option given twice), ``repeatable`` ones appended."""
    def options(tokens):  # option -> its values, in order
        out, key = {}, None
        for tok in tokens:
            if tok.startswith("--"):
                key = tok
                out.setdefault(key, [])
            elif key is not None:
                out[key].append(tok)
        return out

    replace = [o for o in options(extra) if o not in repeatable]
    kept, skip = [], False
    for tok in argv:
        if tok.startswith("--"):
            skip = tok in replace
        if not skip:
            kept.append(tok)
    return kept + extra


def _transcripts(lines):
    """``(command, expected output lines)`` of each ``$ `` line in a block."""
    out, cmd, shown = [], None, []
    for line in lines:
        if line.startswith("$ "):
            if cmd is not None:
                out.append((cmd, shown))
            cmd, shown = line[2:].strip(), []
        elif cmd is not None:
            shown.append(line)
    if cmd is not None:
        out.append((cmd, shown))
    return out


def _command_lines(lines):
    """Shell lines of a block without transcripts: continuations joined, comments dropped."""
    joined, buf = [], ""
    for line in lines:
        line = re.sub(r"\s+#.*$", "", line) if not line.lstrip().startswith("#") else ""
        if line.rstrip().endswith("\\"):
            buf += line.rstrip()[:-1] + " "
            continue
        buf += line
        if buf.strip():
            joined.append(buf.strip())
        buf = ""
    return joined


def _cases():
    cases = []
    for doc in DOCS:
        for i, block in enumerate(_blocks((ROOT / doc).read_text())):
            if any(line.startswith("$ ") for line in block):
                cases += [pytest.param("transcript", cmd, shown, id=f"{doc}:{cmd[:60]}")
                          for cmd, shown in _transcripts(block)]
            elif block and re.match(r"(?:[A-Z_]+=\S+ +)*(\.venv/bin/|make |bash |benchmarks/|pip |wamkit )",
                                    block[0].lstrip()):
                cases += [pytest.param("command", cmd, None, id=f"{doc}:{cmd[:60]}") for cmd in _command_lines(block)]
    return cases


def _wamkit_argv(cmd: str) -> tuple[dict[str, str], list[str]] | None:
    """``(environment variables set before it, arguments)`` of a wamkit command line, else None."""
    argv = shlex.split(cmd)
    env = {}
    while argv and re.fullmatch(r"[A-Z_]+=.*", argv[0]):
        key, value = argv.pop(0).split("=", 1)
        env[key] = value
    if argv and argv[0] in ("wamkit", ".venv/bin/wamkit"):
        return env, argv[1:]
    return None


def _run(argv, capsys, env=None):
    """Exit status and output lines: in this process, or in a fresh one when the command sets
    environment variables (they change how plugins load, which this process did once)."""
    from wamkit.cli import main

    if env:
        r = subprocess.run([str(Path(sys.executable).with_name("wamkit")), *argv], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, env={**os.environ, **env}, timeout=300)
        return r.returncode, r.stdout.splitlines()
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, (out.out + out.err).splitlines()


def _matches(got: list[str], shown: list[str]) -> bool:
    while shown and not shown[-1].strip():  # the blank line before the next `$`
        shown = shown[:-1]
    pattern = "".join(r"(?:[^\n]*\n)*?" if s.strip() == "..." else re.escape(s.rstrip()) + r"\n" for s in shown)
    return re.fullmatch(pattern, "".join(g.rstrip() + "\n" for g in got)) is not None


def _check_long(argv):
    """Parse with the real parser; resolve and plan the config it names."""
    from wamkit.cli import build_parser
    from wamkit.core.config.presets import resolve
    from wamkit.core.plan import plan
    from wamkit.core.registry import registry

    parser = build_parser([e.obj for e in registry().entries("command")])
    args = parser.parse_args(argv)
    if getattr(args, "preset", None):
        plan(resolve(args.preset, args.config, args.sets), encoders=False)


def _check_other(cmd: str) -> None:
    argv = shlex.split(cmd)
    if argv[0] == "make":
        targets = re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(), re.M)
        assert argv[1] in targets, f"make target {argv[1]!r} is not in the Makefile ({targets})"
        return
    paths = [a for a in argv if re.match(r"(scripts|benchmarks|plugins|tests)/", a)]
    for a in paths:
        assert (ROOT / a).exists(), f"{a} does not exist"
    if argv[0].endswith("python") and "-c" in argv[:-1]:  # `python -c CODE`: the snippet runs here
        import subprocess
        import sys

        r = subprocess.run([sys.executable, "-c", argv[argv.index("-c") + 1]], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 0 and r.stdout.strip(), f"`{cmd}`: exit {r.returncode}\n{r.stderr[-2000:]}"
        return
    if "-m" in argv[:-1]:  # `python -m module`: the module must be importable here
        import importlib.util

        module = argv[argv.index("-m") + 1]
        assert importlib.util.find_spec(module) is not None, f"`{cmd}`: no module {module!r}"
        return
    assert paths or "pip" in argv or any(p in cmd for p in PLACEHOLDERS), f"nothing to check in {cmd!r}"


@pytest.mark.parametrize("kind, cmd, shown", _cases())
def test_doc_command(kind, cmd, shown, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # files a command writes (mask.png) land here
    parsed = _wamkit_argv(cmd)
    if parsed is None:
        _check_other(cmd)
        return
    env, argv = parsed
    if kind == "transcript":
        code, got = _run(argv, capsys, env)
        assert _matches(got, shown), f"`{cmd}` printed (exit {code}):\n" + "\n".join(got)
        return
    if argv[0] in QUICK:
        code, got = _run(argv, capsys, env)
        assert code == 0, f"`{cmd}` exited {code}:\n" + "\n".join(got)
    else:
        assert argv[0] in LONG, f"`{cmd}`: add verb {argv[0]!r} to QUICK or LONG"
        _check_long(argv)


def test_the_docs_show_commands():
    kinds = [p.values[0] for p in _cases()]
    assert kinds.count("transcript") >= 10 and kinds.count("command") >= 20
