"""Frozen dataclass settings from a parsed table (TOML), every key checked.

One reader for every configuration class of the package (recon's too: detect must not
import recon, the other way round is allowed): unknown keys are errors that name the
table, nested settings classes are read from sub-tables, and lists become tuples where
the default is one (TOML has no tuples).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Self, TypeVar

T = TypeVar("T")


def _default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return dataclasses.MISSING


def settings_from_dict(cls: type[T], data: dict, where: str) -> T:
    """Give ``cls`` built from ``data``; ``where`` names the table in errors.

    Raises
    ------
    ValueError
        An unknown key, or a sub-table where a plain value belongs (the message names
        the table, the keys and the known ones).
    """
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a table, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown} (known: {sorted(fields)})")
    values = {}
    for key, value in data.items():
        default = _default(fields[key])
        if dataclasses.is_dataclass(default):
            value = settings_from_dict(type(default), value, f"{where}.{key}")
        elif isinstance(value, dict):
            raise ValueError(f"{where}: {key} is a setting, not a table")
        elif isinstance(default, tuple) and isinstance(value, list):
            value = tuple(value)
        else:
            value = _checked(default, value, f"{where}: {key}")
        values[key] = value
    return cls(**values)


def _checked(default: Any, value: Any, where: str) -> Any:
    """Give ``value``, refused if of another kind than the default's: a switch given as
    the string "false" would be true, a number given as a string would fail far from the
    file. A whole float where a count belongs becomes an int."""
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int | float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
    elif isinstance(default, str):
        ok = isinstance(value, str)
    else:
        return value
    if not ok:
        raise ValueError(f"{where} must be a {type(default).__name__}, got {value!r}")
    if isinstance(default, int) and not isinstance(default, bool) and isinstance(value, float):
        if not value.is_integer():
            raise ValueError(f"{where} must be a whole number, got {value!r}")
        return int(value)
    return value


class FromTable:
    """Mixin for frozen settings dataclasses: ``from_dict`` reads one from a TOML table.

    ``TABLE`` names the table in error messages.
    """

    TABLE: ClassVar[str] = "settings"

    @classmethod
    def from_dict(cls, data: dict) -> Self:
        """Give the settings of a TOML table (sub-tables for nested settings).

        Raises
        ------
        ValueError
            An unknown key (the message names it and the known ones).
        """
        return settings_from_dict(cls, data, cls.TABLE)
