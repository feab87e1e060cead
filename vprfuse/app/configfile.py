"""The ``--config`` TOML file of the command line: read it and check it against :data:`SCHEMA` before any work.

``[topics]`` and ``[extract]`` follow :data:`SCHEMA`; ``[localizer]`` and its sub-tables (``[localizer.odometry]``,
``[localizer.graph]``, ...) the localizers' settings (:mod:`vprfuse.fusion.core.settings`, docs/settings.md).
A mistake (an unknown table or key, a value of the wrong type or out of range, ``topics = "..."`` where a
``[topics]`` table is meant) is one :class:`~vprfuse.errors.ConfigError` naming the file, the table and the key.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vprfuse.errors import ConfigError
from vprfuse.fusion.core.settings import ROOT, config_from_dict, did_you_mean

__all__ = ["SCHEMA", "descriptor_name", "load_config"]

# A check returns None when the value is acceptable, else what was expected.
Check = Callable[[Any], str | None]


def _string(v: Any) -> str | None:
    return None if isinstance(v, str) and v else "a non-empty string"


def descriptor_name(v: Any) -> str | None:
    """None for a registered image descriptor's name, else what was expected (the ``--descriptor`` flag's check
    too)."""
    from vprfuse.datasets.descriptors import available_descriptors

    names = available_descriptors()
    return None if isinstance(v, str) and v in names else f"one of the descriptors {', '.join(names)}"


def _boolean(v: Any) -> str | None:
    return None if isinstance(v, bool) else "true or false"


def number_in(lo: float, hi: float, unit: str = "") -> Check:
    """Check for a number (not a boolean, not NaN) with ``lo < v <= hi``; ``hi = inf`` admits ``inf``."""

    def check(v: Any) -> str | None:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and lo < v <= hi
        upper = "inf (no limit)" if math.isinf(hi) else f"{hi:g}{unit}"
        return None if ok else f"a number greater than {lo:g} and at most {upper}"

    return check


#: Table -> key -> check of its value. Add a key here when a subcommand starts reading one.
SCHEMA: dict[str, dict[str, Check]] = {
    "topics": {"image": _string, "odom": _string, "gt": _string, "descriptor": _string},
    "extract": {
        "descriptor": descriptor_name,
        "rate_hz": number_in(0.0, 1000.0, " Hz"),
        "max_speed": number_in(0.0, math.inf),  # m/s, read by datasets.bags (odometry plausibility)
        "max_yaw_rate": number_in(0.0, math.inf),  # rad/s
        "allow_partial": _boolean,
        "allow_gaps": _boolean,  # frames in a gap of the odometry or ground truth left out and counted
    },
}

_TOML_TYPES = ((bool, "a boolean"), (int, "an integer"), (float, "a float"), (str, "a string"), (list, "an array"))


def _describe(v: Any) -> str:
    if isinstance(v, dict):
        return "a table"
    return next((name for t, name in _TOML_TYPES if isinstance(v, t)), f"a {type(v).__name__}")


def load_config(path: str | os.PathLike[str] | None) -> dict[str, dict[str, Any]]:
    """Read and check a ``--config`` file; ``{}`` when ``path`` is empty.

    Returns
    -------
    dict
        ``{table: {key: value}}`` with only the tables and keys of :data:`SCHEMA`, and ``localizer``: the
        ``[localizer]`` table as written (checked; :func:`vprfuse.fusion.core.settings.config_from_dict` builds it).
    """
    if not path:
        return {}
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: config file not found" if not p.exists() else f"{p}: config path is not a file")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read config file ({exc})") from None
    tables = ", ".join(f"[{t}]" for t in (*SCHEMA, ROOT))
    for table, body in data.items():
        if table == ROOT:
            config_from_dict(body, where=str(p))
            continue
        if table not in SCHEMA:
            hint = did_you_mean(table, [*SCHEMA, ROOT])
            raise ConfigError(f"{p}: unknown table or key '{table}'; {hint}expected the tables {tables}")
        keys = ", ".join(SCHEMA[table])
        if not isinstance(body, dict):
            raise ConfigError(
                f"{p}: key '{table}' is {_describe(body)}; expected a table [{table}] with keys {keys}, e.g. "
                f'[{table}] then {next(iter(SCHEMA[table]))} = "..."'
            )
        for key, value in body.items():
            check = SCHEMA[table].get(key)
            if check is None:
                hint = did_you_mean(key, list(SCHEMA[table]))
                raise ConfigError(f"{p}: unknown key '{key}' in [{table}]; {hint}expected one of {keys}")
            expected = check(value)
            if expected:
                raise ConfigError(f"{p}: [{table}] {key} is {value!r}; expected {expected}")
    return data
