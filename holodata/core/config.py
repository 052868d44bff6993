"""Reading TOML configuration files, with one-line errors (tomllib on 3.11+, tomli on 3.10)."""

from __future__ import annotations

import os
from pathlib import Path

from holodata.core.errors import HoloError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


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
