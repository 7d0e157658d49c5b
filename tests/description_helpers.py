"""Robot descriptions written back as TOML, for tests that hand a file to the CLI."""

from __future__ import annotations

import math
from typing import Any


def _value(v: Any) -> str:
    if isinstance(v, float):
        return (
            "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        )
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return str(v)


def dump(raw: dict[str, Any]) -> str:
    """The description's shape as TOML: name, [tables], [[joint]]."""
    lines = [f"name = {_value(raw['name'])}"]
    for table in ("control", "payload", "rest"):
        lines.append(f"[{table}]")
        lines += [f"{k} = {_value(v)}" for k, v in raw[table].items()]
    for joint in raw["joint"]:
        lines.append("[[joint]]")
        lines += [f"{k} = {_value(v)}" for k, v in joint.items()]
    return "\n".join(lines) + "\n"
