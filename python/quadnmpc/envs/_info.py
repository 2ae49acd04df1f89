"""The vector envs' info dict, built key by key on first access (``LazyInfo``)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from quadnmpc._core import InfoSnapshot

__all__ = ["LazyInfo"]


class _Pending:
    """The placeholder value of a key not built yet (never handed out)."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "<pending>"


_PENDING = _Pending()


class LazyInfo(dict):
    """A ``dict`` of one step's batched info whose arrays are built on first access.

    The step copies the info fields out of the Rust buffers (an ``InfoSnapshot``: a few percent
    of the step); each key's array and ``_key`` mask is built from that copy the first time it is
    read, and kept. So a loop that never reads ``info["state"]`` never builds it, and an info
    read after later steps still holds its own step's values.

    It is a real ``dict`` (``isinstance(info, dict)``, Gymnasium's wrappers accept it): its
    keys, ``len``, ``in`` and order are the eager dict's from the start; reading values through
    any path (``info[k]``, ``get``, ``items``, ``values``, ``{**info}``, ``dict(info)``, ``==``,
    ``repr``, ``copy``, ``pickle``) gives the built arrays, equal to ``BatchEnv.infos()``. Keys
    may be set and deleted as in any dict.
    """

    __slots__ = ("_snapshot",)

    def __init__(self, snapshot: InfoSnapshot) -> None:
        super().__init__()
        self._snapshot = snapshot
        for key in snapshot.keys:
            dict.__setitem__(self, key, _PENDING)
            dict.__setitem__(self, "_" + key, _PENDING)

    def _build(self, key: Any) -> Any:
        mask = isinstance(key, str) and key.startswith("_")
        value = self._snapshot.mask() if mask else self._snapshot.value(key)
        dict.__setitem__(self, key, value)
        return value

    def _build_all(self) -> None:
        for key in [k for k, v in dict.items(self) if v is _PENDING]:
            self._build(key)

    def __getitem__(self, key: Any) -> Any:
        value = dict.__getitem__(self, key)
        return self._build(key) if value is _PENDING else value

    def get(self, key: Any, default: Any = None) -> Any:
        return self[key] if key in self else default

    def __iter__(self) -> Iterator[Any]:
        # Defined here (not inherited) so that ``{**info}``, ``dict(info)`` and ``update(info)``
        # read the values through ``__getitem__`` rather than the dict's storage.
        return dict.__iter__(self)

    def items(self) -> Any:
        self._build_all()
        return dict.items(self)

    def values(self) -> Any:
        self._build_all()
        return dict.values(self)

    def pop(self, key: Any, *default: Any) -> Any:
        if key in self:
            value = self[key]
            dict.__delitem__(self, key)
            return value
        return dict.pop(self, key, *default)

    def popitem(self) -> tuple[Any, Any]:
        self._build_all()
        return dict.popitem(self)

    def setdefault(self, key: Any, default: Any = None) -> Any:
        return self[key] if key in self else dict.setdefault(self, key, default)

    def copy(self) -> dict[str, Any]:
        """A plain ``dict`` of every built value."""
        self._build_all()
        return dict(dict.items(self))

    __copy__ = copy

    def __deepcopy__(self, memo: dict[int, Any]) -> dict[str, Any]:
        import copy

        return copy.deepcopy(self.copy(), memo)

    def __reduce__(self) -> tuple[Any, ...]:
        return (dict, (self.copy(),))

    def __eq__(self, other: object) -> bool:
        self._build_all()
        if isinstance(other, LazyInfo):
            other._build_all()
        return dict.__eq__(self, other)

    def __ne__(self, other: object) -> bool:
        eq = self.__eq__(other)
        return eq if eq is NotImplemented else not eq

    __hash__ = None  # type: ignore[assignment]

    def __or__(self, other: Any) -> Any:
        if not isinstance(other, dict):
            return NotImplemented
        return {**self, **other}

    def __ror__(self, other: Any) -> Any:
        if not isinstance(other, dict):
            return NotImplemented
        return {**other, **self}

    def __repr__(self) -> str:
        self._build_all()
        return dict.__repr__(self)
