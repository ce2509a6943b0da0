"""Named places in the rows of the compiled kernels' arrays, each defined once.

The compiled step keeps its state in rows of float and integer arrays (numba compiles loops
over arrays, not over objects). A :class:`Row` declares one such row as a list of
:class:`Place` s, each with its name, size, unit and meaning, and for what an environment
reports, the ``info`` key it is reported under. From that one declaration come:

* :attr:`Row.at`, a named tuple of the places' offsets. The kernels index with it
  (``ints[i, I.k]``, ``row[O.applied:O.applied + 3]``); numba freezes a global named tuple
  into compile-time constants, so this compiles to the same code as a literal offset;
* :attr:`Row.size`, the row's length, which the arrays are made with;
* :meth:`Row.slice` and :meth:`Row.get` for the Python side, and :meth:`Row.info_places` for
  what ``info`` reports.

Adding a field to the step is one :class:`Place` in its row's declaration and the code that
writes and reads it; no offset is kept by hand. A module that declares a :class:`Row` used by a
kernel is listed in :data:`prs3_env.robot.compiled.KERNEL_MODULES` (so is this one), so that a
change of a declaration recompiles the kernels that froze its offsets.
"""

from __future__ import annotations

import keyword
from collections import namedtuple
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Place", "Row"]


@dataclass(frozen=True)
class Place:
    """One named place of a :class:`Row`.

    name: a Python identifier, unique in its row; size: the number of values (3 for one per
    slider); unit: SI unit of its values ('' for counts, codes and flags); doc: what it holds;
    info: the ``info`` key an environment reports it under (None: not reported), or one key
    per value (a tuple of ``size`` keys: each value a float of its own); integer: reported as
    ``np.int64`` (the encoders' counts), else float.
    """

    name: str
    size: int = 1
    unit: str = ""
    doc: str = ""
    info: str | tuple[str, ...] | None = None
    integer: bool = False

    def __post_init__(self) -> None:
        if not self.name.isidentifier() or keyword.iskeyword(self.name) \
                or self.name.startswith("_"):
            raise ValueError(f"Place.name must be a public identifier, got {self.name!r}")
        if isinstance(self.size, bool) or not isinstance(self.size, int) or self.size < 1:
            raise ValueError(f"Place {self.name!r}: size must be a whole number >= 1, got "
                             f"{self.size!r}")
        if isinstance(self.info, tuple) and len(self.info) != self.size:
            raise ValueError(f"Place {self.name!r}: info names one key per value, so "
                             f"{self.size} keys, got {len(self.info)}")


class Row:
    """A row of a kernel's array: its places in order, their offsets and the row's size."""

    def __init__(self, title: str, *places: Place) -> None:
        names = [p.name for p in places]
        if not places:
            raise ValueError(f"Row {title!r} needs at least one place")
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ValueError(f"Row {title!r}: places {repeated} are declared twice")
        self.title = title
        self.places = places
        offsets, offset = [], 0
        for place in places:
            offsets.append(offset)
            offset += place.size
        #: the row's length
        self.size = offset
        self._offset = dict(zip(names, offsets, strict=True))
        self._place = {p.name: p for p in places}
        tuple_type = namedtuple("Places", names)  # type: ignore[misc]
        #: the places' offsets by name, what the compiled kernels index with
        self.at: Any = tuple_type(*offsets)

    def __repr__(self) -> str:
        return f"Row({self.title!r}, {self.size} values: {', '.join(self._offset)})"

    def place(self, name: str) -> Place:
        """The place called ``name``; ``KeyError`` naming the row's places otherwise."""
        try:
            return self._place[name]
        except KeyError:
            raise KeyError(f"{self.title} has no place {name!r}; its places: "
                           f"{', '.join(self._offset)}") from None

    def offset(self, name: str) -> int:
        """Where ``name`` starts in the row."""
        self.place(name)
        return self._offset[name]

    def slice(self, name: str) -> slice:
        """The row's slice of ``name``."""
        start = self.offset(name)
        return slice(start, start + self._place[name].size)

    def get(self, rows: NDArray[Any], name: str) -> Any:
        """``name``'s values in ``rows`` (one row (size,) or many (n, size)): a view, the
        place's values along the last axis (a size-1 place without that axis)."""
        place = self.place(name)
        start = self._offset[name]
        if place.size == 1:
            return rows[..., start]
        return rows[..., start:start + place.size]

    def info_places(self) -> tuple[Place, ...]:
        """The places an environment reports in ``info``, in the row's order."""
        return tuple(p for p in self.places if p.info is not None)

    def zeros(self, *shape: int, dtype: Any = np.float64) -> NDArray[Any]:
        """An array of ``shape`` rows of this row, zero."""
        return np.zeros((*shape, self.size), dtype=dtype)

    def describe(self) -> str:
        """A markdown table of the places: name, offset, size, unit, info key, meaning."""
        lines = [f"{self.title} ({self.size} values)", "",
                 "| place | offset | size | unit | info | meaning |",
                 "| --- | ---: | ---: | --- | --- | --- |"]
        for p in self.places:
            info = ", ".join(p.info) if isinstance(p.info, tuple) else (p.info or "")
            lines.append(f"| `{p.name}` | {self._offset[p.name]} | {p.size} | {p.unit} | "
                         f"{info} | {p.doc} |")
        return "\n".join(lines)
