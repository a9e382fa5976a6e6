"""Observations whose camera images are rendered when they are read, not when the env steps.

A WAM re-plans every 8 of 16 actions and Diffusion Policy or ACT read every observation, so an
env that renders every camera after every step renders frames nobody looks at: on Meta-World two
64×64 renders are ~2/3 of a step's cost, on LIBERO a frame costs 0.1–0.6 s. A
:class:`LazyObservation` is a plain ``dict`` of the protocol's keys
(:mod:`wamkit.runtime.eval.protocol`) in which each image starts *pending*: its loader renders it
from the simulator the first time anything reads it (``obs[k]``, ``get``, ``values``, ``items``,
``dict(obs)``, ``{**obs}``, ``==``, pickling), and the result is kept. Keys, ``in`` and ``len``
need no render.

A loader renders the env's *current* state, so a pending image can be read only until the env
steps, resets or closes again. Reading it later raises :class:`StaleObservation` instead of
returning a frame of another step (on ``close`` the env renders its last observation's pending
images first, so an observation read after its env is closed still works). Randomness that an
image needs (pixel noise) is drawn when the observation is made, in the order an eager env drew
it, so a lazy episode is bit-identical to an eager one (``tests/test_lazy_observation.py``).
"""

from __future__ import annotations

from typing import Any, Callable, Iterator, Mapping


class StaleObservation(RuntimeError):
    """A pending image read after its env moved on (stepped, reset or closed)."""


class _Pending:
    __slots__ = ()

    def __repr__(self) -> str:
        return "<pending render>"


PENDING = _Pending()


class LazyObservation(dict):
    """``dict`` of an observation; the values named in ``loaders`` render on first read.

    ``ready``: the values known now (state, task); ``loaders``: key → ``() -> value`` (a render);
    ``current``: ``() -> bool``, whether the env still holds the state this observation shows.
    Keys keep the order images first (as the loaders are given), then ``ready``'s."""

    __slots__ = ("_loaders", "_current")

    def __init__(self, ready: Mapping[str, Any], loaders: Mapping[str, Callable[[], Any]],
                 current: Callable[[], bool]) -> None:
        super().__init__()
        for k in loaders:
            dict.__setitem__(self, k, PENDING)
        for k, v in ready.items():
            dict.__setitem__(self, k, v)
        self._loaders = dict(loaders)
        self._current = current

    # ------------------------------------------------------------------ rendering
    def pending(self) -> list[str]:
        """The keys not rendered yet."""
        return [k for k, v in dict.items(self) if v is PENDING]

    def _load(self, key: str) -> Any:
        if not self._current():
            raise StaleObservation(
                f"observation key {key!r} was not read before its env stepped, reset or closed, so the frame it "
                f"showed is gone (images render when first read: read what you need before the next env.step, "
                f"or keep dict(observation))")
        value = self._loaders[key]()  # a render that raises leaves the loader: the next read tries again
        del self._loaders[key]
        dict.__setitem__(self, key, value)
        return value

    def materialize(self) -> "LazyObservation":
        """Render every pending image now (while the env still shows this observation's state)."""
        for k in self.pending():
            self._load(k)
        return self

    def release(self) -> None:
        """The env is about to move on: render what is pending now if it is still current (used
        on ``close``), else nothing."""
        if self._current():
            self.materialize()

    # ------------------------------------------------------------------ the dict API, rendering on read
    def __getitem__(self, key: str) -> Any:
        value = dict.__getitem__(self, key)
        return self._load(key) if value is PENDING else value

    def get(self, key: str, default: Any = None) -> Any:
        return self[key] if key in self else default

    def __iter__(self) -> Iterator[str]:  # also routes dict(obs) / {**obs} through __getitem__
        return iter(dict.keys(self))

    def values(self):
        return dict.values(self.materialize())

    def items(self):
        return dict.items(self.materialize())

    def copy(self) -> dict[str, Any]:
        """A plain ``dict`` with every image rendered."""
        return dict(self.items())

    def pop(self, key: str, *default: Any) -> Any:
        if key in self:
            value = self[key]
            dict.pop(self, key)
            return value
        return dict.pop(self, key, *default)

    def popitem(self) -> tuple[str, Any]:
        key = next(reversed(dict.keys(self)))
        return key, self.pop(key)

    def setdefault(self, key: str, default: Any = None) -> Any:
        if key in self:
            return self[key]
        dict.__setitem__(self, key, default)
        return default

    def __setitem__(self, key: str, value: Any) -> None:
        self._loaders.pop(key, None)
        dict.__setitem__(self, key, value)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, LazyObservation):
            other.materialize()
        return dict.__eq__(self.materialize(), other)

    def __ne__(self, other: object) -> bool:
        return not self == other

    __hash__ = None  # type: ignore[assignment]

    def __reduce__(self):
        return dict, (dict(self.items()),)

    def __repr__(self) -> str:
        return f"LazyObservation({dict.__repr__(self)})"


class FrameClock:
    """The env's side of :class:`LazyObservation`: which state the env shows now, and its last
    observation. Call :meth:`advance` before the simulator changes state (step, reset) and
    :meth:`close` before it goes away; :meth:`observe` makes the observation of the state now."""

    def __init__(self, lazy: bool = True) -> None:
        self.lazy = lazy
        self.frame = 0
        self.last: LazyObservation | None = None
        self.renders = 0
        """Images rendered so far (for benchmarks: against steps × cameras)."""

    def advance(self) -> None:
        self.frame += 1
        self.last = None

    def observe(self, ready: Mapping[str, Any], loaders: Mapping[str, Callable[[], Any]]) -> LazyObservation:
        frame = self.frame

        def counted(load: Callable[[], Any]) -> Callable[[], Any]:
            def run() -> Any:
                self.renders += 1
                return load()
            return run

        obs = LazyObservation(ready, {k: counted(f) for k, f in loaders.items()}, lambda: self.frame == frame)
        self.last = obs
        return obs.materialize() if not self.lazy else obs

    def close(self) -> None:
        if self.last is not None:
            self.last.release()
        self.advance()
