"""Named token groups and the joint sequence layout.

Every token that takes part in joint (mixture-of-transformers) attention belongs to a
:class:`TokenGroup`. Components *declare* groups; the core concatenates them into a
:class:`TokenLayout` in declaration order, and mask policies write rules over group
names, never over indices.

Example (Fast-WAM, one reference latent frame of 4 tokens, 2 future frames, 3 actions)::

    ref    [0, 4)    expert=video   frames 0
    video  [4, 12)   expert=video   frames 1..2 (noisy)
    action [12, 15)  expert=action
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Iterable, Iterator


@dataclass(frozen=True)
class TokenGroup:
    """One named, contiguous run of tokens in the joint sequence.

    Attributes:
        name: unique group name used by mask rules (``"ref"``, ``"video"``, ``"action"``...).
        expert: name of the expert (``"video"``, ``"action"``) or branch stream that
            computes the group's q/k/v and residual updates.
        length: number of tokens L.
        frame_size: tokens per latent frame for frame-structured groups (0: unstructured).
        first_frame: temporal position of the group's first frame; token ``j`` sits at
            frame ``first_frame + j // frame_size``. Used by frame-aware mask patterns.
        source: what fills the group: ``"ref"`` (clean reference latents), ``"future"``
            (noisy future latents), ``"action"``, or ``"stream"`` (a branch stream).
        noisy: the group carries a flow-matching time (it is denoised).
        inference: the group exists at inference time (noisy future video does not).
        layers: active layer span ``(start, stop)``; ``None`` means every layer.
    """

    name: str
    expert: str
    length: int
    frame_size: int = 0
    first_frame: int = 0
    source: str = ""
    noisy: bool = False
    inference: bool = True
    layers: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ValueError(f"token group name {self.name!r} must be a non-empty identifier")
        if self.length < 0:
            raise ValueError(f"token group {self.name!r}: length must be >= 0, got {self.length}")
        if self.frame_size and self.length % self.frame_size:
            raise ValueError(
                f"token group {self.name!r}: length {self.length} is not a multiple of "
                f"frame_size {self.frame_size}"
            )

    def frame_ids(self) -> list[int]:
        """Temporal position of each token, ``[L]`` (all ``first_frame`` when unstructured)."""
        if not self.frame_size:
            return [self.first_frame] * self.length
        return [self.first_frame + j // self.frame_size for j in range(self.length)]

    def active_at(self, layer: int) -> bool:
        """Whether the group takes part in attention at ``layer``."""
        return self.layers is None or self.layers[0] <= layer < self.layers[1]


@dataclass(frozen=True)
class TokenLayout:
    """The ordered groups of one joint sequence, with their offsets."""

    groups: tuple[TokenGroup, ...]
    _offsets: dict[str, tuple[int, int]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        offsets: dict[str, tuple[int, int]] = {}
        start = 0
        for g in self.groups:
            if g.name in offsets:
                raise ValueError(f"token group {g.name!r} is declared twice in one layout")
            offsets[g.name] = (start, start + g.length)
            start += g.length
        object.__setattr__(self, "_offsets", offsets)
        # the layout as a tuple of plain values: what per-geometry memos are keyed by (a compiled
        # graph can look that up; torch.compile cannot hash the dataclass itself)
        object.__setattr__(self, "key", tuple(tuple(getattr(g, f.name) for f in fields(TokenGroup)) for g in self.groups))
        object.__setattr__(self, "_hash", hash(self.key))

    def __hash__(self) -> int:
        return self._hash

    @classmethod
    def of(cls, groups: Iterable[TokenGroup]) -> "TokenLayout":
        return cls(tuple(groups))

    def __iter__(self) -> Iterator[TokenGroup]:
        return iter(self.groups)

    def __contains__(self, name: object) -> bool:
        return name in self._offsets

    def __getitem__(self, name: str) -> TokenGroup:
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(f"no token group {name!r}; groups: {', '.join(self.names)}")

    @property
    def names(self) -> list[str]:
        return [g.name for g in self.groups]

    @property
    def total(self) -> int:
        """Sequence length S of the whole layout."""
        return sum(g.length for g in self.groups)

    def span(self, name: str) -> slice:
        """Index range of group ``name`` in this layout."""
        if name not in self._offsets:
            raise KeyError(f"no token group {name!r}; groups: {', '.join(self.names)}")
        return slice(*self._offsets[name])

    def select(self, keep) -> "TokenLayout":
        """Sub-layout of the groups for which ``keep(group)`` is true, order preserved."""
        return TokenLayout(tuple(g for g in self.groups if keep(g)))

    def at_layer(self, layer: int) -> "TokenLayout":
        """Groups active at ``layer``."""
        return self.select(lambda g: g.active_at(layer))

    def for_inference(self) -> "TokenLayout":
        """Groups that exist at inference time."""
        return self.select(lambda g: g.inference)
