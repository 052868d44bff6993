"""Configuration files: TOML documents read with one-line errors, and frozen dataclasses filled from them.

`dataclass_from_dict` is the one loader of every holo config (retarget mappings, score thresholds, pipelines,
training runs): tables fill nested dataclasses, lists fill tuples, and a key the dataclass does not have is
refused with its dotted path (`ppo.epoch`), so that a typo is never silently ignored. TOML is read with tomllib on
3.11+, tomli on 3.10.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from holodata.core.errors import HoloError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

T = TypeVar("T")


def read_toml(path: str | os.PathLike) -> dict:
    """The TOML document at `path` as a dict; a missing or malformed file is a `HoloError`."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise HoloError(path, "config file not found") from None
    except OSError as e:
        raise HoloError(path, f"cannot read config ({e.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise HoloError(path, f"not valid TOML ({e})") from None


def dataclass_from_dict(cls: type[T], data: Mapping, *, base: T | None = None,
                        path: str | os.PathLike | None = None, where: str = "") -> T:
    """The dataclass `cls` filled from `data` (e.g. a TOML table, or `dataclasses.asdict` of one).

    Keys are field names. A field whose type is a dataclass takes a table (filled the same way, over the
    base's value); a tuple takes a list; bool, int, float and str fields take a value of that kind (an int
    for a float); other types take the value as it is. Fields `data` leaves out keep `base`'s values, or
    the defaults. An unknown key, a value of the wrong kind or a missing required field is a `HoloError`
    naming `path` and the key's dotted path (`where` is the prefix of `data`'s keys); so is a `HoloError`
    the dataclass itself raises about its values.
    """
    if not isinstance(data, Mapping):
        raise HoloError(path, f"{where or 'the config'} must be a table, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    check_keys(data, fields, path, where)
    hints = typing.get_type_hints(cls)
    values = {}
    for name, f in fields.items():
        inner = None if base is None else getattr(base, name)
        if name in data:
            values[name] = _value(hints[name], data[name], inner, path, _join(where, name))
        elif base is not None:
            values[name] = inner
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise HoloError(path, f"missing config key {_join(where, name)!r}")
    try:
        return cls(**values)
    except HoloError as e:  # the dataclass's own check of its values: name the file it came from
        if e.path is not None or path is None:
            raise
        raise HoloError(path, e.problem) from None


def check_keys(data: Mapping, known, path: str | os.PathLike | None = None, where: str = "") -> None:
    """Refuse the first key of `data` that is not in `known`, naming its dotted path (for a table laid out
    otherwise than a dataclass)."""
    for key in data:
        if key not in known:
            raise HoloError(path, f"unknown config key {_join(where, key)!r} (known: {', '.join(known)})")


def dataclass_from_toml(cls: type[T], path: str | os.PathLike) -> T:
    """`dataclass_from_dict` over the TOML file at `path`."""
    return dataclass_from_dict(cls, read_toml(path), path=path)


def _join(where: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{where}[{key}]"
    return f"{where}.{key}" if where else key


def _value(tp: Any, value: Any, base: Any, path, where: str) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return dataclass_from_dict(tp, value, base=base, path=path, where=where)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        kinds = [a for a in args if a is not type(None)]
        return _value(kinds[0], value, base, path, where) if len(kinds) == 1 else value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise HoloError(path, f"{where} must be a list, got {value!r}")
        if not args:
            return tuple(value)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        elif len(args) != len(value):
            raise HoloError(path, f"{where} must be a list of {len(args)}, got {value!r}")
        return tuple(_value(kind, v, None, path, _join(where, i))
                     for i, (kind, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict and len(args) == 2:
        if not isinstance(value, Mapping):
            raise HoloError(path, f"{where} must be a table, got {value!r}")
        return {k: _value(args[1], v, None, path, _join(where, k)) for k, v in value.items()}
    if tp is bool and not isinstance(value, bool):
        raise HoloError(path, f"{where} must be true or false, got {value!r}")
    if tp in (int, float) and (isinstance(value, bool) or not isinstance(value, int if tp is int else (int, float))):
        raise HoloError(path, f"{where} must be {'a whole' if tp is int else 'a'} number, got {value!r}")
    if tp is str and not isinstance(value, str):
        raise HoloError(path, f"{where} must be a string, got {value!r}")
    return value
