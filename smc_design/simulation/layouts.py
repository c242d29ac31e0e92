"""Named layouts of the vectors the closed loop passes around (its state, its record, the
metric accumulator), so that no module slices another module's vectors by arithmetic."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Layout"]


@dataclass(frozen=True)
class Layout:
    """Consecutive named blocks of one vector, each block a sequence of named entries.

    Examples
    --------
    >>> layout = Layout.of(plant=["x", "y"], controller=[], held=["v_held"])
    >>> layout.size, layout.slice("held"), layout.names
    (3, slice(2, 3, None), ('x', 'y', 'v_held'))
    >>> layout.part([1.0, 2.0, 3.0], "plant")
    [1.0, 2.0]
    >>> layout.index("y")
    1
    """

    blocks: tuple[tuple[str, tuple[str, ...]], ...]

    @classmethod
    def of(cls, **blocks: Iterable[str]) -> Layout:
        """A layout from ``block=entry names`` keywords, in order."""
        return cls(tuple((name, tuple(entries)) for name, entries in blocks.items()))

    @property
    def size(self) -> int:
        """The vector's length."""
        return sum(len(entries) for _, entries in self.blocks)

    @property
    def names(self) -> tuple[str, ...]:
        """Every entry's name, in vector order."""
        return tuple(name for _, entries in self.blocks for name in entries)

    def slice(self, block: str) -> slice:
        """Where ``block`` lies in the vector."""
        start = 0
        for name, entries in self.blocks:
            if name == block:
                return slice(start, start + len(entries))
            start += len(entries)
        raise KeyError(f"no block {block!r} (blocks: {', '.join(n for n, _ in self.blocks)})")

    def part(self, vector: Sequence[Any] | Any, block: str) -> Any:
        """The entries of ``block`` in ``vector`` (first axis; a list, array or CasADi vector)."""
        return vector[self.slice(block)]

    def index(self, entry: str) -> int:
        """The position of the entry named ``entry``."""
        return self.names.index(entry)

    def count(self, block: str) -> int:
        """How many entries ``block`` has."""
        where = self.slice(block)
        return where.stop - where.start
