#!/usr/bin/env python
"""Generate docs/config-reference.md from the live configuration schema.

    .venv/bin/python scripts/gen_config_docs.py            # write docs/config-reference.md
    .venv/bin/python scripts/gen_config_docs.py --check    # exit 1 if the file is stale

The schema is built from the registry (``wamkit.core.config.schema.build_schema``), so the
reference follows the code: one table per config section (``field | type | default |
description``, from each field's ``description``), the size profiles of
``wamkit.core.config.dims.SIZES``, and one table per registered component config.

Which plugins are documented: the built-ins, plus the entry-point plugins named in
``DOCUMENTED_PLUGINS`` or ``--plugins``. Other installed plugins are not loaded, so the
output (and ``--check``) does not depend on what else is installed in the environment.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import sys
import types
import typing
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
OUTPUT = ROOT / "docs" / "config-reference.md"

DOCUMENTED_PLUGINS: tuple[str, ...] = ()
"""Entry-point plugin names whose components belong in the reference (besides the built-ins)."""

if str(ROOT) not in sys.path:  # run from a checkout without an installed wamkit
    sys.path.insert(0, str(ROOT))


# --------------------------------------------------------------------------- formatting


def _cell(text: str) -> str:
    """Text safe inside a markdown table cell."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _value(val: Any) -> str:
    """A default value as YAML/JSON, in backticks."""
    from pydantic import BaseModel

    if isinstance(val, BaseModel):
        val = val.model_dump(mode="json")
    if isinstance(val, tuple):
        val = list(val)
    return f"`{json.dumps(val, ensure_ascii=False)}`"


def _constraints(metadata: list[Any]) -> list[str]:
    out = []
    for m in metadata:
        for attr, sym in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
            v = getattr(m, attr, None)
            if v is not None and type(m).__name__.lower() == attr:
                out.append(f"{sym} {v:g}" if isinstance(v, (int, float)) else f"{sym} {v}")
    return out


class Formatter:
    """Renders annotations, knowing which config class belongs to which component kind
    and which nested model is documented in which section."""

    def __init__(self, config_kinds: dict[type, str], section_paths: dict[type, str]):
        self.config_kinds = config_kinds
        self.section_paths = section_paths

    def annotation(self, ann: Any) -> str:
        origin = typing.get_origin(ann)
        args = typing.get_args(ann)
        if ann is type(None):
            return "null"
        if origin is typing.Annotated:
            return self.annotation(args[0])
        if origin in (typing.Union, types.UnionType):
            members = [a for a in args if a is not type(None)]
            nullable = len(members) < len(args)
            kinds = {self._kind_of(m) for m in members}
            if members and None not in kinds and len(kinds) == 1:
                text = f"{kinds.pop()} config"
            else:
                text = " or ".join(self.annotation(m) for m in members)
            return f"{text} or null" if nullable else text
        if origin is typing.Literal:
            if len(args) == 1:
                return f"`{args[0]}`"
            return "one of " + ", ".join(f"`{a}`" for a in args)
        if origin is list:
            return f"list[{self.annotation(args[0])}]"
        if origin is tuple:
            return "[" + ", ".join(self.annotation(a) for a in args) + "]"
        if origin is dict:
            return f"map {self.annotation(args[0])} → {self.annotation(args[1])}"
        kind = self._kind_of(ann)
        if kind is not None:
            return f"{kind} config"
        if ann in self.section_paths:
            return f"mapping (`{self.section_paths[ann]}`)"
        return getattr(ann, "__name__", str(ann))

    def _kind_of(self, ann: Any) -> str | None:
        origin = typing.get_origin(ann)
        if origin is typing.Annotated:
            return self._kind_of(typing.get_args(ann)[0])
        if origin in (typing.Union, types.UnionType):
            kinds = {self._kind_of(a) for a in typing.get_args(ann) if a is not type(None)}
            return kinds.pop() if len(kinds) == 1 else None
        return self.config_kinds.get(ann)

    def default(self, info: Any, required_note: str = "required") -> str:
        from pydantic import BaseModel
        from pydantic_core import PydanticUndefined

        from wamkit.core.interfaces import ComponentConfig

        if info.default_factory is not None:
            val = info.default_factory()
            if isinstance(val, ComponentConfig):
                return f"`{{type: {val.type}}}`"
            if isinstance(val, BaseModel):
                return "section defaults"
            return _value(val)
        if info.default is PydanticUndefined:
            return required_note
        return _value(info.default)

    def table(self, model: type, required_note: str = "required") -> list[str]:
        lines = ["| field | type | default | description |", "|---|---|---|---|"]
        for name, info in model.model_fields.items():
            typ = ", ".join([self.annotation(info.annotation), *_constraints(info.metadata)])
            lines.append(
                f"| `{name}` | {_cell(typ)} | {_cell(self.default(info, required_note))} "
                f"| {_cell(info.description or '')} |"
            )
        return lines


def _doc(cls: type) -> str:
    """First paragraph of a class docstring, on one line, RST literals as markdown."""
    return " ".join((inspect.getdoc(cls) or "").split("\n\n")[0].split()).replace("``", "`")


# --------------------------------------------------------------------------- generation


def _sections(model: type, path: str) -> list[tuple[str, type]]:
    """``(path, model)`` for ``model`` and every nested section model, depth first."""
    from pydantic import BaseModel

    from wamkit.core.interfaces import ComponentConfig

    out = [(path, model)]
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel) and not issubclass(ann, ComponentConfig):
            out += _sections(ann, f"{path}.{name}" if path else name)
    return out


def generate() -> str:
    from wamkit.core.config.dims import SIZES, ModelDims
    from wamkit.core.config.schema import SCHEMA_VERSION, SLOTS, build_schema
    from wamkit.core.interfaces import KINDS
    from wamkit.core.registry import registry

    reg = registry()
    schema = build_schema(reg)
    sections = _sections(schema, "")
    config_kinds = {e.obj.Config: kind for kind in KINDS for e in reg.entries(kind)}
    fmt = Formatter(config_kinds, {model: path or "(top level)" for path, model in sections})
    slot_paths = {kind: path for kind, (path, _) in SLOTS.items()} | {"target": "model.targets.<name>"}

    plugins = sorted(n for n, info in reg.plugins.items() if not info.builtin)
    out = [
        "# Configuration reference",
        "",
        "<!-- Generated by scripts/gen_config_docs.py from the live schema. Do not edit by hand;",
        "     rerun `.venv/bin/python scripts/gen_config_docs.py` after changing a config class. -->",
        "",
        f"Schema version {SCHEMA_VERSION}. Documented plugins: the built-ins"
        + (f", {', '.join(f'`{p}`' for p in plugins)}." if plugins else " only."),
        "Every section forbids unknown fields. Resolution order: component defaults < preset",
        "(after its `extends` chain) < `--config FILE` < `--set a.b=c`; see",
        "[architecture.md](architecture.md#configuration).",
        "",
        "Contents: " + ", ".join(f"`{p or '(top level)'}`" for p, _ in sections)
        + ", size profiles, components.",
        "",
    ]

    for path, model in sections:
        out += [f"## `{path or '(top level)'}`", ""]
        if _doc(model):
            out += [_doc(model), ""]
        note = "from `model.size`" if model is ModelDims else "required"
        out += fmt.table(model, note) + [""]
        if model is ModelDims:
            out += _size_profiles(SIZES, ModelDims)

    out += [
        "## Components",
        "",
        "A component slot holds a mapping whose `type` names a registered component; the other",
        "keys are that component's config. Changing `type` in an overlay or `--set` replaces the",
        "whole mapping. Kinds are listed in the order of `wamkit.core.interfaces.KINDS`, components",
        "by name.",
        "",
    ]
    for kind in KINDS:
        entries = reg.entries(kind)
        slot = slot_paths.get(kind)
        out += [f"### {kind}", ""]
        out += [f"Config path: `{slot}`." if slot else "No config slot in the schema yet.", ""]
        if not entries:
            out += ["No component of this kind is registered yet.", ""]
            continue
        for e in entries:
            cls = e.obj
            out += [f"#### {kind} `{e.name}`", ""]
            summary = _doc(cls)
            origin = f"Registered by plugin `{e.plugin}`."
            out += [f"{summary} {origin}" if summary else origin, ""]
            out += fmt.table(cls.Config) + [""]
    return "\n".join(out).rstrip() + "\n"


def _size_profiles(sizes: dict[str, dict[str, int]], dims_model: type) -> list[str]:
    names = list(sizes)
    lines = [
        "### Size profiles",
        "",
        "`model.size` fills every field of `model.dims` from one of these profiles (in the",
        "order of `wamkit.core.config.dims.SIZES`); a field given explicitly under `model.dims`",
        "overrides the profile's value.",
        "",
        "| field | " + " | ".join(f"`{n}`" for n in names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for field in dims_model.model_fields:
        lines.append(f"| `{field}` | " + " | ".join(str(sizes[n].get(field, "")) for n in names) + " |")
    lines.append("| `attn_dim` (derived: `num_heads * head_dim`) | "
                 + " | ".join(str(sizes[n]["num_heads"] * sizes[n]["head_dim"]) for n in names) + " |")
    return lines + [""]


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="do not write; exit 1 if the file on disk differs from the generated text")
    parser.add_argument("--output", type=Path, default=OUTPUT, help=f"default: {OUTPUT.relative_to(ROOT)}")
    parser.add_argument("--plugins", default=",".join(DOCUMENTED_PLUGINS), metavar="NAME[,NAME]",
                        help="entry-point plugins to document besides the built-ins")
    args = parser.parse_args(argv)

    # The registry is loaded lazily on first use, so this decides which plugins it sees.
    os.environ["WAMKIT_LOAD_PLUGINS"] = args.plugins
    text = generate()

    if args.check:
        current = args.output.read_text() if args.output.exists() else None
        if current != text:
            state = "is missing" if current is None else "is out of date"
            print(f"{args.output}: {state}; regenerate it with "
                  f"`.venv/bin/python scripts/gen_config_docs.py`", file=sys.stderr)
            return 1
        print(f"{args.output}: up to date")
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
