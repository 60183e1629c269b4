"""The value semantics of canhil's small records (specs, presets, frames), read off each class's ``_fields``.

Written here rather than taken from :mod:`dataclasses`: a dataclass generates its methods with ``exec`` when its
module is imported, and ``dataclasses`` imports ``inspect``; on the path of ``canhil sim`` that was a tenth of
a 10 s run. These methods are generic and cost nothing to define. Each record writes its own ``__init__``, so
its signature, defaults and checks sit in one place; it takes the fields in ``_fields`` order, by position or by
name, since :meth:`Record.replace`, pickling and copying all go through it (every copy is checked again).

The other small records of the start-up path are NamedTuples when they are immutable and need no checks (the
cheapest to create, by the million in the hot paths), and plain classes with slots when they are mutable and
never compared (configurations, counters, the clock's events); none of them is a dataclass, for the reason above.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:  # only type checkers need it: at run time the bound, a string, would be compiled into a ForwardRef
    from typing import TypeVar

    R = TypeVar("R", bound="Record")


class Record:
    """Equality by type and fields, a repr, :meth:`replace` and pickling through ``__init__``."""

    __slots__ = ()
    _fields: ClassVar[tuple[str, ...]] = ()
    _not_compared: ClassVar[tuple[str, ...]] = ()  # fields left out of equality, hash and repr

    def _compared(self) -> tuple[Any, ...]:
        return tuple(getattr(self, name) for name in self._fields if name not in self._not_compared)

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self._compared() == other._compared()  # type: ignore[attr-defined]

    __hash__ = None  # type: ignore[assignment]  # a mutable record is not hashable (see Frozen)

    def __repr__(self) -> str:
        shown = (f"{name}={getattr(self, name)!r}" for name in self._fields if name not in self._not_compared)
        return f"{type(self).__name__}({', '.join(shown)})"

    def __reduce__(self) -> tuple[type, tuple[Any, ...]]:
        return type(self), tuple(getattr(self, name) for name in self._fields)

    def _field_values(self) -> dict[str, Any]:
        """The fields by name (values as they are, not copied)."""
        return {name: getattr(self, name) for name in self._fields}

    def replace(self: R, **changes: Any) -> R:
        """A copy with some fields changed, built (and checked) by ``__init__``."""
        unknown = sorted(set(changes) - set(self._fields))
        if unknown:
            raise TypeError(f"{type(self).__name__} has no field(s) {', '.join(unknown)}")
        return type(self)(**{**self._field_values(), **changes})

    def _assign(self, values: dict[str, Any]) -> None:
        """Set every field from ``values`` (typically the ``locals()`` of ``__init__``); works on frozen records."""
        for name in self._fields:
            object.__setattr__(self, name, values[name])


class Frozen(Record):
    """A :class:`Record` that cannot be changed after ``__init__``, and so can be hashed."""

    __slots__ = ()

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable: cannot set {name!r}")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable: cannot delete {name!r}")

    def __hash__(self) -> int:
        return hash(self._compared())
