"""Text in and out: config text as read from files and the command line (a TOML file, a regular UTF-8
file, capped, or a ``--set`` value, nested no deeper than any config field), the one error type of the
config, and anyone's text (an error, a stored reason, a folder name) shown on one printable line.

No dependency on the config tree (``config`` imports this), so the readers' limits sit in one place.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

CONFIG_MAX_BYTES = 16 << 20  # a config file is a few KB; /dev/zero or a FIFO must not be read forever
CONFIG_MAX_DEPTH = 16       # the deepest config value (teachers.N.zones.N.cells.N.N) is 7 levels deep


TEXT_CAP = 500              # characters of text shown on one line (errors, reasons): long enough to understand


class ConfigError(ValueError):
    """A configuration value is invalid; the message is one line naming field, value and range."""


def shown(value: Any, cap: int = 60) -> str:
    """A value in a one-line message: its repr, cut at ``cap`` characters."""
    try:
        text = repr(value)
    except ValueError:  # an integer of more than 4300 digits has no repr
        return f"<a {type(value).__name__} too large to show>"
    return text if len(text) <= cap else text[:cap] + "..."


def one_line(text: object, cap: int = TEXT_CAP) -> str:
    """``text`` on one printable line of at most ``cap`` characters: whitespace runs (newlines too) become
    one space, a character that does not print becomes "?", a longer text ends in "…". For every line
    the command prints, the store records as a reason and the dashboard shows (store text is anyone's text)."""
    text = " ".join(str(text).split())
    text = "".join(ch if ch.isprintable() else "?" for ch in text[:cap + 1])
    return text if len(text) <= cap else text[:cap - 1] + "…"


def read_toml(path: str | Path) -> dict:
    """A TOML file: a regular file of UTF-8 text, at most CONFIG_MAX_BYTES, nested at most CONFIG_MAX_DEPTH."""
    path = Path(path)
    try:
        if path.exists() and not path.is_file():
            raise ConfigError(f"config file {path} is not a regular file")
        with open(path, "rb") as fh:
            raw = fh.read(CONFIG_MAX_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
    if len(raw) > CONFIG_MAX_BYTES:
        raise ConfigError(f"config file {path} is larger than {CONFIG_MAX_BYTES:,} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {path} is not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: TOML syntax error: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: values nested too deeply") from None
    except ValueError:  # a number of more than 4300 digits
        raise ConfigError(f"{path}: a number too large for any field") from None
    check_depth(data, str(path))
    return data


def check_depth(data: Any, where: str) -> None:
    """Refuse values nested deeper than any config field (copying or merging them would recurse)."""
    stack = [(data, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, (dict, list)):
            if depth > CONFIG_MAX_DEPTH:
                raise ConfigError(f"{where}: values nested more than {CONFIG_MAX_DEPTH} levels deep")
            items = value.values() if isinstance(value, dict) else value
            stack.extend((v, depth + 1) for v in items if isinstance(v, (dict, list)))


def parse_value(text: str) -> Any:
    """A ``--set`` value: a TOML literal (number, bool, string, array, inline table) or a bare string."""
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError:
        raise ConfigError(f"--set value {shown(text)} is nested too deeply") from None
    except ValueError:  # a number of more than 4300 digits
        raise ConfigError(f"--set value {shown(text)} is a number too large for any field") from None
    check_depth(value, f"--set value {shown(text)}")
    return value
