"""The localizers' settings as data: :class:`~vprfuse.fusion.core.config.LocalizerConfig` to and from nested dicts.

A ``[localizer]`` TOML table (a ``--config`` file, a sweep manifest) or a recorded ``metrics.json`` / ``run.json``
holds the same tree as the dataclasses: each field whose type is a dataclass is a sub-table (``[localizer.odometry]``,
``[localizer.graph]``, ...), every other field a key. The schema is read from the dataclasses themselves: the keys
and defaults from :func:`dataclasses.fields`, the types from their hints, the ranges from each class's own
``validate()``, and the one-line meaning of each key from the ``Parameters`` section of the class docstring. A field
added to a dataclass (and documented there) is settable without touching this module.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import inspect
import re
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from vprfuse.errors import ConfigError
from vprfuse.fusion.core.config import LocalizerConfig

__all__ = [
    "ROOT",
    "Setting",
    "config_from_dict",
    "config_to_dict",
    "describe",
    "did_you_mean",
    "merge_settings",
    "section_meaning",
    "sections_of",
    "settings_of",
]

#: The table that holds the settings in a TOML file.
ROOT = "localizer"


@dataclass(frozen=True)
class Setting:
    """One settable key: its table (``localizer.graph``), name, default, hint and one-line meaning."""

    table: str
    key: str
    default: Any
    hint: Any
    meaning: str


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_section(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _plain_text(rst: str) -> str:
    """Docstring text on one line, without reST roles: ``:mod:`x``` and ````x```` become ```x```."""
    text = re.sub(r":(?:mod|func|class|meth|attr|data):`~?", "`", " ".join(rst.split()))
    return text.replace("``", "`")


@functools.cache
def _meanings(cls: type) -> dict[str, str]:
    """``{field: first sentence of its entry}`` from the ``Parameters`` section of ``cls``'s docstring.

    An entry may name several fields (``a, b : float, int``); they share its text.
    """
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    out: dict[str, str] = {}
    try:
        start = next(i for i in range(len(lines) - 1) if lines[i] == "Parameters" and set(lines[i + 1]) == {"-"})
    except StopIteration:
        return out
    names: list[str] = []
    text: list[str] = []

    def flush() -> None:
        if names:
            joined = _plain_text(" ".join(text))
            # the first sentence: up to a full stop before a space and a capital or a backtick
            sentence = re.split(r"(?<=\.)\s+(?=[A-Z`(])", joined, maxsplit=1)[0]
            out.update(dict.fromkeys(names, sentence))

    for line in lines[start + 2 :]:
        if line and not line.startswith(" "):
            if set(line) == {"-"}:  # the next section's underline: its heading went into the last entry
                text.pop()
                break
            flush()
            names = [n.strip() for n in line.split(" : ")[0].split(",")]
            text = []
        elif line.strip():
            text.append(line.strip())
    flush()
    return out


def _unset_or(hint: Any) -> Any:
    """``X`` of ``X | None``."""
    rest = [a for a in typing.get_args(hint) if a is not type(None)]
    if len(rest) != 1:
        raise TypeError(f"settings: no TOML form for the type {hint!r} (one type or None)")
    return rest[0]


def describe(hint: Any) -> str:
    """What a value of type ``hint`` is, in words (``"a number"``, ``"one of 'a', 'b'"``)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is bool:
        return "true or false"
    if hint is int:
        return "an integer"
    if hint is float:
        return "a number"
    if hint is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(f'"{a}"' if isinstance(a, str) else repr(a) for a in args)
    if origin in (types.UnionType, typing.Union) and type(None) in args:
        return describe(_unset_or(hint)) + " (or unset)"
    if origin is tuple:
        inner = {describe(a) for a in args}
        what = inner.pop() if len(inner) == 1 else "values"
        return f"an array of {len(args)} " + ("numbers" if what == "a number" else what)
    if origin is dict:
        return "a table of " + describe(args[1]).removeprefix("a ").removeprefix("an ") + "s by name"
    raise TypeError(f"settings: no TOML form for the type {hint!r}")


def settings_of(cls: type = LocalizerConfig, table: str = ROOT) -> Iterator[Setting]:
    """Every settable key of ``cls`` and its sections, depth first, in field order (keys before sub-tables)."""
    hints = _hints(cls)
    default = cls()
    fields = dataclasses.fields(cls)
    meanings = _meanings(cls)
    for f in fields:
        if not _is_section(hints[f.name]):
            yield Setting(table, f.name, getattr(default, f.name), hints[f.name], meanings.get(f.name, ""))
    for f in fields:
        if _is_section(hints[f.name]):
            yield from settings_of(hints[f.name], f"{table}.{f.name}")


def section_meaning(cls: type) -> str:
    """The first line of ``cls``'s docstring."""
    return _plain_text(inspect.cleandoc(cls.__doc__ or "").splitlines()[0])


def sections_of(cls: type = LocalizerConfig, table: str = ROOT) -> Iterator[tuple[str, type]]:
    """``(table, dataclass)`` of ``cls`` and every section below it, depth first."""
    yield table, cls
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if _is_section(hints[f.name]):
            yield from sections_of(hints[f.name], f"{table}.{f.name}")


# ---------------------------------------------------------------------------------------------------------------
# dict -> dataclasses
class _Bad(Exception):
    """A value that does not fit its key: ``expected`` says what would."""

    def __init__(self, expected: str, key: str | None = None):
        super().__init__(expected)
        self.expected, self.key = expected, key


def _got(v: Any) -> str:
    if isinstance(v, Mapping):
        return "a table"
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    return repr(v)


def _value(v: Any, hint: Any, default: Any) -> Any:
    """``v`` as a value of type ``hint`` (a dict is laid over ``default``); raises :class:`_Bad`."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    is_number = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
    if hint is bool:
        if isinstance(v, (bool, np.bool_)):
            return bool(v)
    elif hint is int:
        if is_number and isinstance(v, (int, np.integer)):
            return int(v)
    elif hint is float:
        if is_number:
            return float(v)
    elif hint is str:
        if isinstance(v, str):
            return v
    elif origin is Literal:
        if any(v == a and type(v) is type(a) for a in args):
            return v
    elif origin in (types.UnionType, typing.Union) and type(None) in args:
        if v is None:  # a record's null: unset (TOML has no null; leave the key out there)
            return None
        return _value(v, _unset_or(hint), default)
    elif origin is tuple:
        if isinstance(v, (list, tuple)) and len(v) == len(args):
            try:
                return tuple(_value(x, a, None) for x, a in zip(v, args, strict=True))
            except _Bad:
                pass
    elif origin is dict:
        if isinstance(v, Mapping):
            out = dict(default or {})
            for k, x in v.items():
                if out and k not in out:  # the default names every admissible key (the kernels)
                    raise _Bad(_unknown(k, list(out)), key=k)
                try:
                    out[k] = _value(x, args[1], None)
                except _Bad as exc:
                    raise _Bad(exc.expected, key=k) from None
            return out
    else:
        raise TypeError(f"settings: no TOML form for the type {hint!r}")
    raise _Bad(f"expected {describe(hint)}, got {_got(v)}")


def did_you_mean(name: str, known: list[str]) -> str:
    """``"did you mean 'x'? "`` for the known name nearest ``name`` (difflib), or ``""`` when none is near."""
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    return f"did you mean '{close[0]}'? " if close else ""


def _unknown(key: str, known: list[str], elsewhere: str | None = None) -> str:
    hint = did_you_mean(key, known) or (f"did you mean [{elsewhere}] {key}? " if elsewhere else "")
    return f"unknown key; {hint}expected one of {', '.join(known)}"


def _where(key: str) -> str | None:
    """The table that holds ``key`` somewhere in the tree (for a key put in the wrong table)."""
    return next((s.table for s in settings_of() if s.key == key), None)


_VALIDATE = re.compile(r"^config: (?:\w+ )?field '([\w.]+)' (.*)$")


def _build(cls: type, data: Any, table: str, root: str, base: Any) -> Any:
    """An instance of ``cls`` from ``data`` laid over ``base``; raises :class:`ConfigError` (without the file)."""
    shown = root + table[len(ROOT) :]
    if not isinstance(data, Mapping):
        raise ConfigError(f"[{shown}]: expected a table, got {_got(data)}")
    hints = _hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    values: dict[str, Any] = {}
    for key, v in data.items():
        if key not in names:
            elsewhere = _where(key)
            elsewhere = None if elsewhere is None else root + elsewhere[len(ROOT) :]
            raise ConfigError(f"[{shown}] {key}: {_unknown(key, names, elsewhere)}")
        hint = hints[key]
        if _is_section(hint):
            if not isinstance(v, Mapping):
                raise ConfigError(f"[{shown}] {key}: expected a table [{shown}.{key}], got {_got(v)}")
            values[key] = _build(hint, v, f"{table}.{key}", root, getattr(base, key))
            continue
        try:
            values[key] = _value(v, hint, getattr(base, key))
        except _Bad as exc:
            where = f"{key}.{exc.key}" if exc.key is not None else key
            raise ConfigError(f"[{shown}] {where}: {exc.expected}") from None
    out = dataclasses.replace(base, **values)
    validate = getattr(out, "validate", None)
    if validate is not None:
        try:
            validate()
        except ConfigError as exc:
            m = _VALIDATE.match(str(exc))
            text = f"{m.group(1)}: {m.group(2)}" if m else str(exc).removeprefix("config: ")
            raise ConfigError(f"[{shown}] {text}") from None
    return out


def config_from_dict(
    data: Mapping[str, Any] | None,
    where: str = "",
    base: LocalizerConfig | None = None,
    root: str = ROOT,
) -> LocalizerConfig:
    """The settings of a ``[localizer]`` table (or a recorded one) laid over ``base``, checked.

    Parameters
    ----------
    data : mapping
        ``{key: value, section: {key: value}}`` as :func:`tomllib.loads` or :func:`json.loads` gives it; a key left
        out keeps ``base``'s value, a ``None`` (JSON null) unsets a field that may be unset, a dict field (the kernel
        widths) is laid over ``base``'s.
    where : str
        What to name first in an error, e.g. the file.
    base : LocalizerConfig, optional
        The settings the table changes (default ``LocalizerConfig()``).
    root : str
        The table's name in messages (``pairs.localizer`` in a manifest's pair).

    Raises
    ------
    ConfigError
        One line naming ``where``, the table and the key: an unknown key (with the nearest known one), a value of
        the wrong type, or one the dataclass's ``validate()`` refuses.
    """
    try:
        return _build(LocalizerConfig, {} if data is None else data, ROOT, root, base or LocalizerConfig())
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}" if where else str(exc)) from None


# ---------------------------------------------------------------------------------------------------------------
# dataclasses -> dict
def _plain(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return config_to_dict(v)
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return v


def config_to_dict(config: Any) -> dict[str, Any]:
    """Every field of ``config`` (a :class:`LocalizerConfig` or one of its sections) as plain JSON types.

    Sections are nested dicts, tuples lists, an unset field ``None``; :func:`config_from_dict` of the result gives
    the same settings back (leave the ``None`` keys out to write it as TOML).
    """
    return {f.name: _plain(getattr(config, f.name)) for f in dataclasses.fields(config)}


def merge_settings(*layers: Mapping[str, Any] | None) -> dict[str, Any]:
    """Lay setting tables over each other, later ones winning key by key (sub-tables merged, not replaced)."""
    out: dict[str, Any] = {}
    for layer in layers:
        for k, v in (layer or {}).items():
            if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
                out[k] = merge_settings(out[k], v)
            else:
                out[k] = merge_settings(v) if isinstance(v, Mapping) else v
    return out
