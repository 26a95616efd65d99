"""Typed result records (frozen dataclasses) to and from the JSON files the commands write.

Results travel between ``eval``, ``bench explore``, the summaries and the report code as these
records rather than as nested dicts whose key paths each module repeats. The JSON layout is the
one the files have always had: an optional field (default ``None``) is left out while it is
``None``, as older files lack the fields added since, so a stored file reads and writes back the
same data.

The module sits below every layer but :mod:`eme_nav.errors` and :mod:`eme_nav.options`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from eme_nav.errors import EmeNavError
from eme_nav.options import optional_type

T = TypeVar("T")
R = TypeVar("R", bound="JsonRecord")


class RecordError(EmeNavError, ValueError):
    """A results file that does not hold the record it should (a key missing or unknown, a wrong type)."""


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, vars(sys.modules[cls.__module__]))


def to_json(record: Any) -> Any:
    """Plain JSON data of a record (nested records, lists, tuples and dicts of them).

    A field whose default is ``None`` is left out while it is ``None`` (files written before it existed lack
    it too); a field without a default is always written, ``null`` included."""
    if dataclasses.is_dataclass(record) and not isinstance(record, type):
        return {
            f.name: to_json(value)
            for f in dataclasses.fields(record)
            if (value := getattr(record, f.name)) is not None or f.default is not None
        }
    if isinstance(record, (list, tuple)):
        return [to_json(v) for v in record]
    if isinstance(record, Mapping):
        return {k: to_json(v) for k, v in record.items()}
    return record


def from_json(cls: type[T], data: Any, where: str) -> T:
    """The record ``cls`` from ``to_json``'s data; ``where`` (a file and key path) names a misfit."""
    return _read(cls, data, where)


def _read(tp: Any, data: Any, where: str) -> Any:
    tp, optional = optional_type(tp)
    if data is None:
        if optional or tp is Any:
            return None
        raise RecordError(f"{where}: a value is missing (null)")
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):  # the first alternative that reads (float | list[float])
        for alternative in typing.get_args(tp):
            try:
                return _read(alternative, data, where)
            except RecordError:
                continue
        raise RecordError(f"{where}: {data!r} is none of {tp}")
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _read_record(tp, data, where)
    if origin in (list, tuple):
        if not isinstance(data, list):
            raise RecordError(f"{where}: expected a list, got {type(data).__name__}")
        args = typing.get_args(tp)
        item = args[0] if args else Any
        values = [_read(item, v, f"{where}[{i}]") for i, v in enumerate(data)]
        return values if origin is list else tuple(values)
    if origin is dict:
        if not isinstance(data, Mapping):
            raise RecordError(f"{where}: expected a mapping, got {type(data).__name__}")
        _, value_type = typing.get_args(tp) or (str, Any)
        return {k: _read(value_type, v, f"{where}.{k}") for k, v in data.items()}
    if tp is float:  # an int is a float here, as in JSON; kept as the file holds it (1 stays 1)
        if isinstance(data, bool) or not isinstance(data, (int, float)):
            raise RecordError(f"{where}: expected a number, got {data!r}")
    elif tp in (int, str, bool) and (not isinstance(data, tp) or (tp is int and isinstance(data, bool))):
        raise RecordError(f"{where}: expected {tp.__name__}, got {data!r}")
    return data


def _read_record(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, Mapping):
        raise RecordError(f"{where}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise RecordError(f"{where}: unknown key(s) {', '.join(unknown)} for a {cls.__name__}")
    required = [
        name
        for name, f in fields.items()
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING and name not in data
    ]
    if required:
        raise RecordError(f"{where}: missing key(s) {', '.join(required)} of a {cls.__name__}")
    hints = _hints(cls)
    return cls(**{name: _read(hints[name], value, f"{where}.{name}") for name, value in data.items()})


class JsonRecord:
    """A record's file methods (for frozen dataclasses): ``to_json``, ``from_json`` and ``read``.

    ``what`` names the kind of file in the error for one that does not parse."""

    what = "results file"

    def to_json(self) -> dict:
        return to_json(self)

    @classmethod
    def from_json(cls: type[R], data: dict, where: str | None = None) -> R:
        return from_json(cls, data, where or cls.__name__)

    @classmethod
    def read(cls: type[R], path: str | Path) -> R:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise RecordError(f"{path}: not a readable {cls.what} ({exc})") from None
        return cls.from_json(data, str(path))
