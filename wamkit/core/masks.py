"""Attention masks as block rules over named token groups.

A rule reads ``"query -> key[, key...]: pattern"``: tokens of group ``query`` may attend
to tokens of each listed ``key`` group according to ``pattern``. Everything not granted
by a rule is denied. A later rule for the same (query, key) pair replaces an earlier one,
so a preset or a target can override a policy's default cell. The resulting mask is
boolean ``[S, S]``: rows are queries, columns are keys, ``True`` means "may attend"
(the convention of ``torch.nn.functional.scaled_dot_product_attention``).

Patterns are registered classes (hook ``register_mask_patterns``; :class:`MaskPattern`): a
pattern maps the two groups' tokens to a boolean block. The built-ins
(:mod:`wamkit.components.masks`) are block-level functions of the groups' frame ids:

==============  =========================================================
``full``        every query token sees every key token
``none``        nothing (useful to override an inherited rule)
``frame_causal`` query frame >= key frame
``same_frame``  query frame == key frame
``diagonal``    token i sees token i only (groups of equal length)
==============  =========================================================
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, Iterable, Mapping, Sequence

import torch

from wamkit.core.tokens import TokenGroup, TokenLayout

class MaskPattern(ABC):
    """A mask pattern: which tokens of a query group may attend to which tokens of a key group."""

    kind: ClassVar[str] = "mask_pattern"
    name: ClassVar[str] = ""

    @abstractmethod
    def block(self, query: TokenGroup, key: TokenGroup) -> torch.Tensor:
        """Boolean ``[query.length, key.length]`` on the CPU (True: may attend); a pair of groups
        the pattern cannot relate raises :class:`MaskRuleError` naming both."""


def frame_ids(group: TokenGroup) -> torch.Tensor:
    """``[L]`` long: the frame of each token of ``group`` (what frame-wise patterns compare)."""
    return torch.tensor(group.frame_ids(), dtype=torch.long, device="cpu")


def check_pattern_names(rules: Iterable["MaskRule"], allowed: Iterable[str]) -> None:
    """Raise a :class:`MaskRuleError` for the first rule whose pattern is not in ``allowed`` (the
    registered pattern names), listing them."""
    allowed = sorted(allowed)
    for rule in rules:
        if rule.pattern not in allowed:
            raise MaskRuleError(f"unknown mask pattern {rule.pattern!r} in rule '{rule}' (allowed: {', '.join(allowed)})")


def checked_block(pattern: "MaskPattern", where: str, query: TokenGroup, key: TokenGroup) -> torch.Tensor:
    """``pattern.block(query, key)`` if it is boolean ``[Lq, Lk]``, else a :class:`MaskRuleError`
    starting with ``where``."""
    block = pattern.block(query, key)
    want = (query.length, key.length)
    if not isinstance(block, torch.Tensor) or block.dtype != torch.bool or tuple(block.shape) != want:
        got = f"{block.dtype} {tuple(block.shape)}" if isinstance(block, torch.Tensor) else type(block).__name__
        raise MaskRuleError(f"{where} gave {got} for {query.name} -> {key.name}; expected torch.bool {want}")
    return block.cpu()


class MaskRuleError(ValueError):
    """A rule that cannot be parsed or does not fit the layout."""


_RULE_RE = re.compile(r"^\s*([\w\s,]+?)\s*->\s*([\w\s,]+?)\s*(?::\s*(\w+))?\s*$")


@dataclass(frozen=True)
class MaskRule:
    """``query -> key: pattern`` for one (query group, key group) block."""

    query: str
    key: str
    pattern: str = "full"

    def __post_init__(self) -> None:
        if not (isinstance(self.pattern, str) and self.pattern.isidentifier()):
            raise MaskRuleError(f"mask pattern {self.pattern!r} in rule {self} is not a name")

    def __str__(self) -> str:
        return f"{self.query} -> {self.key}: {self.pattern}"

    @classmethod
    def parse(cls, text: str) -> list["MaskRule"]:
        """Parse ``"q1, q2 -> k1, k2: pattern"`` (pattern defaults to ``full``) into rules."""
        m = _RULE_RE.match(text) if isinstance(text, str) else None
        if not m:
            raise MaskRuleError(
                f"cannot parse mask rule {text!r}; expected 'query[, query] -> key[, key][: pattern]'"
            )
        split = lambda s: [n.strip() for n in s.split(",") if n.strip()]  # noqa: E731
        pattern = m.group(3) or "full"
        return [cls(q, k, pattern) for q in split(m.group(1)) for k in split(m.group(2))]


def parse_rules(rules: Iterable[str | MaskRule]) -> list[MaskRule]:
    out: list[MaskRule] = []
    for r in rules:
        out.extend([r] if isinstance(r, MaskRule) else MaskRule.parse(r))
    return out


def resolve_rules(rules: Iterable[str | MaskRule], layout: TokenLayout) -> dict[tuple[str, str], str]:
    """Final pattern per (query, key) pair; later rules win. Unknown groups are an error."""
    cells: dict[tuple[str, str], str] = {}
    for rule in parse_rules(rules):
        for name in (rule.query, rule.key):
            if name not in layout:
                raise MaskRuleError(
                    f"mask rule '{rule}' names group {name!r}, which is not in the layout "
                    f"(groups: {', '.join(layout.names)})"
                )
        cells[(rule.query, rule.key)] = rule.pattern
    return cells


def build_mask(rules: Iterable[str | MaskRule], layout: TokenLayout,
               patterns: Mapping[str, tuple["MaskPattern", str]]) -> torch.Tensor:
    """Boolean ``[S, S]`` mask of ``layout`` under ``rules`` (default deny). ``patterns``: pattern
    name → (instance, plugin) — what ``Registry.mask_patterns()`` gives; ``wamkit.api.build_mask``
    takes the live registry's."""
    cells = resolve_rules(rules, layout)
    mask = torch.zeros(layout.total, layout.total, dtype=torch.bool, device="cpu")  # masks live on the CPU until used
    check_pattern_names((MaskRule(q, k, p) for (q, k), p in cells.items()), patterns)
    for (qn, kn), pattern in cells.items():
        impl, plugin = patterns[pattern]
        where = f"mask pattern {pattern!r} (plugin {plugin!r})"
        mask[layout.span(qn), layout.span(kn)] = checked_block(impl, where, layout[qn], layout[kn])
    return mask


def block_summary(mask: torch.Tensor, layout: TokenLayout) -> list[list[str]]:
    """Per (query group, key group) block: ``"full"``, ``"none"`` or ``"part"``."""
    rows = []
    for q in layout:
        row = []
        for k in layout:
            block = mask[layout.span(q.name), layout.span(k.name)]
            if block.numel() == 0:
                row.append("none")
            elif bool(block.all()):
                row.append("full")
            elif not bool(block.any()):
                row.append("none")
            else:
                row.append("part")
        rows.append(row)
    return rows


_SYMBOL = {"full": "✓", "none": "·", "part": "◐"}


def render_text(mask: torch.Tensor, layout: TokenLayout, title: str = "") -> str:
    """The mask as a labelled block matrix (rows: queries, columns: keys)."""
    names = [f"{g.name}[{g.length}]" for g in layout]
    width = max([len(n) for n in names] + [9])
    head = "query \\ key".rjust(width) + "  " + " ".join(n.center(width) for n in names)
    lines = ([title] if title else []) + [head]
    for name, row in zip(names, block_summary(mask, layout)):
        cells = " ".join(_SYMBOL[c].center(width) for c in row)
        lines.append(name.rjust(width) + "  " + cells)
    lines.append("✓ attends   · blocked   ◐ partial (pattern)")
    return "\n".join(lines)


def render_png(mask: torch.Tensor, layout: TokenLayout, path: str, title: str = "") -> None:
    """Write the token-level mask as a PNG with group boundaries and labels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    size = min(12.0, 5.0 + 0.02 * layout.total)
    fig, ax = plt.subplots(figsize=(size, size))
    ax.imshow(mask.numpy(), cmap="Blues", interpolation="nearest", vmin=0, vmax=1.25)
    ticks, labels, edge = [], [], 0
    for g in layout:
        if g.length:
            ticks.append(edge + g.length / 2 - 0.5)
            labels.append(g.name)
        edge += g.length
        ax.axhline(edge - 0.5, color="k", lw=0.6)
        ax.axvline(edge - 0.5, color="k", lw=0.6)
    ax.set_xticks(ticks, labels, rotation=45, ha="right")
    ax.set_yticks(ticks, labels)
    ax.set_xlabel("key")
    ax.set_ylabel("query")
    if title:
        ax.set_title(title, fontsize=9, wrap=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def groups_seen_by(mask: torch.Tensor, layout: TokenLayout, query: str) -> list[str]:
    """Names of the key groups that any token of ``query`` may attend to."""
    rows = mask[layout.span(query)]
    return [g.name for g in layout if g.length and bool(rows[:, layout.span(g.name)].any())]


def check_mask(mask: torch.Tensor, layout: TokenLayout, where: str = "mask") -> None:
    """Raise if ``mask`` is not boolean ``[S, S]`` or some query row sees nothing."""
    if mask.dtype != torch.bool:
        raise MaskRuleError(f"{where}: dtype must be torch.bool, got {mask.dtype}")
    if tuple(mask.shape) != (layout.total, layout.total):
        raise MaskRuleError(f"{where}: shape must be {(layout.total,) * 2}, got {tuple(mask.shape)}")
    empty = (~mask.any(dim=1)).nonzero().flatten().tolist()
    if empty:
        owner = []
        for i in empty[:5]:
            g = next(g for g in layout if layout.span(g.name).start <= i < layout.span(g.name).stop)
            owner.append(f"{i} ({g.name})")
        raise MaskRuleError(f"{where}: query rows that see nothing: {', '.join(owner)}")


def check_inference_closed(mask: torch.Tensor, layout: TokenLayout) -> None:
    """Raise if a group present at inference attends to a training-only group (then a
    one-pass cache of the inference groups would differ from the joint training pass)."""
    for q in layout:
        if not q.inference:
            continue
        for k in layout:
            if not k.inference and k.length and bool(mask[layout.span(q.name), layout.span(k.name)].any()):
                raise MaskRuleError(f"inference group {q.name!r} attends to training-only group {k.name!r}")


def restrict(mask: torch.Tensor, layout: TokenLayout, sub: TokenLayout) -> torch.Tensor:
    """The block of ``mask`` for the groups of ``sub`` (a sub-layout of ``layout``)."""
    idx = torch.cat([torch.arange(layout.span(g.name).start, layout.span(g.name).stop, device=mask.device) for g in sub]
                    or [torch.empty(0, dtype=torch.long, device=mask.device)])
    return mask[idx][:, idx]


def rows(mask: torch.Tensor, layout: TokenLayout, queries: Sequence[str]) -> torch.Tensor:
    """The rows of ``mask`` that belong to the ``queries`` groups, in their order."""
    idx = torch.cat([torch.arange(layout.span(q).start, layout.span(q).stop, device=mask.device) for q in queries])
    return mask[idx]
