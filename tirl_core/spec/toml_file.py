"""A config as a TOML file ``load_config(config_file=...)`` reads back to the same config.

The dashboard's Launch view saves the experiment it designed with it, so the run is reproduced from
the CLI (``tirl sweep --config FILE ...``). Only what a config holds is written: tables, arrays of
tables, strings, booleans, integers, finite floats and arrays of those; every file written is
parsed back and compared before it is returned, so a value TOML cannot hold fails here, not later.
"""

from __future__ import annotations

import json
import math
import tomllib
from typing import Any

from .config import RunConfig, to_dict
from .text import ConfigError


def _value(value: Any, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"{where}={value!r}: TOML holds finite numbers only")
        return repr(value)
    if isinstance(value, str):
        # JSON string escapes are TOML basic-string escapes; control characters stay escaped
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        if any(isinstance(v, dict) for v in value):
            return "[" + ", ".join(_inline_table(v, f"{where}.{i}") for i, v in enumerate(value)) + "]"
        return "[" + ", ".join(_value(v, f"{where}.{i}") for i, v in enumerate(value)) + "]"
    if isinstance(value, dict):
        return _inline_table(value, where)
    raise ConfigError(f"{where}: cannot write a {type(value).__name__} to TOML")


def _inline_table(table: dict, where: str) -> str:
    return "{ " + ", ".join(f"{_key(k)} = {_value(v, f'{where}.{k}')}" for k, v in table.items()) + " }"


def _key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() and key.isascii() else json.dumps(key)


def dumps(data: dict, header: str = "") -> str:
    """TOML text of a nested dict: scalars first, then sub-tables, then arrays of tables (whose own
    lists of tables, e.g. a teacher's zones, are written inline)."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]

    def table(node: dict, path: str) -> None:
        for k, v in node.items():
            if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(i, dict) for i in v)):
                lines.append(f"{_key(k)} = {_value(v, f'{path}{k}')}")
        for k, v in node.items():
            if isinstance(v, dict):
                lines.extend(["", f"[{path}{_key(k)}]"])
                table(v, f"{path}{_key(k)}.")
        for k, v in node.items():
            if isinstance(v, list) and v and all(isinstance(i, dict) for i in v):
                for item in v:
                    lines.extend(["", f"[[{path}{_key(k)}]]"])
                    for ik, iv in item.items():
                        lines.append(f"{_key(ik)} = {_value(iv, f'{path}{k}.{ik}')}")

    table(data, "")
    text = "\n".join(lines).lstrip("\n") + "\n"
    if tomllib.loads(text) != _plain(data):
        raise ConfigError("the config does not survive a TOML round trip")  # a bug here, not the user's
    return text


def _plain(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _plain(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_plain(v) for v in data]
    return data


def config_toml(cfg: RunConfig, header: str = "") -> str:
    """The whole resolved config as TOML: ``load_config(config_file=...)`` of it equals ``cfg``."""
    return dumps(to_dict(cfg), header)
