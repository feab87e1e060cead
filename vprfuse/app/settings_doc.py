"""``vprfuse config``: every localizer setting as a commented TOML ``[localizer]`` document.

Each key appears under its table with its value and, above it, the one-line meaning the dataclass docstring gives it
and the kind of value it takes (:mod:`vprfuse.fusion.core.settings`); a setting that is unset by default is a
commented-out line. The document parses with :mod:`tomllib` and loads back to the settings it was written from.
docs/settings.md holds the same document (:func:`settings_page` writes it there; a test keeps the two equal).
"""

from __future__ import annotations

import json
import math
import os
import re
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from vprfuse import __version__
from vprfuse.fileio import atomic_file
from vprfuse.fusion.core.config import LocalizerConfig
from vprfuse.fusion.core.settings import config_to_dict, describe, section_meaning, sections_of, settings_of

__all__ = ["PAGE_BEGIN", "PAGE_END", "refresh_settings_page", "settings_document", "settings_page", "toml_value"]

_WIDTH = 118
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def toml_value(v: Any) -> str:
    """``v`` (a plain value of :func:`~vprfuse.fusion.core.settings.config_to_dict`) written as TOML."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else "nan" if math.isnan(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string takes JSON's escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        keys = (k if _BARE_KEY.fullmatch(k) else json.dumps(k) for k in v)
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in zip(keys, v.values(), strict=True)) + " }"
    raise TypeError(f"settings_document: no TOML form for {v!r}")


def _toml_words(text: str) -> str:
    """Python's None / True / False in a docstring as a TOML file says them: unset (the key left out), true, false."""
    words = {"None": "unset", "True": "true", "False": "false"}
    return re.sub(r"`?\b(None|True|False)\b`?", lambda m: words[m.group(1)], text)


def _comment(text: str) -> list[str]:
    return ["# " + line for line in textwrap.wrap(text, _WIDTH - 2)]


def settings_document(config: LocalizerConfig | None = None, source: str | None = None) -> str:
    """Every setting of ``config`` (default: the defaults) as a TOML document with a comment per key.

    Parameters
    ----------
    config : LocalizerConfig, optional
    source : str, optional
        Where the settings came from, named in the header (default: they are the defaults).
    """
    config = LocalizerConfig() if config is None else config
    values = config_to_dict(config)
    origin = f"the settings of {source} over the defaults" if source else "every default"
    lines = [
        f"# vprfuse {__version__}: every setting of the localizers ({origin}; `vprfuse config`).",
        *_comment(
            "A [localizer] table with these sub-tables sets them in a --config file (smooth, compare) or a sweep "
            "manifest (top level and per [[pairs]]); a key left out keeps its default, and a command-line flag "
            "(--odometry-bias) overrides the file. See docs/settings.md."
        ),
    ]
    settings = list(settings_of())
    for table, cls in sections_of():
        lines += ["", *_comment(section_meaning(cls)), f"[{table}]"]
        here = values
        for part in table.split(".")[1:]:
            here = here[part]
        for s in (s for s in settings if s.table == table):
            lines += _comment(f"{_toml_words(s.meaning)} Takes {describe(s.hint)}.")
            value = here[s.key]
            if value is None:
                lines.append(f"# {s.key} = ...  (unset)")
            else:
                lines.append(f"{s.key} = {toml_value(value)}")
    return "\n".join(lines) + "\n"


#: The lines of docs/settings.md between which :func:`settings_page` writes every default setting.
PAGE_BEGIN = "<!-- the settings: written by vprfuse.app.settings_doc.settings_page from the code; do not edit -->"
PAGE_END = "<!-- end of the settings -->"


def settings_page(page: str) -> str:
    """``page`` (the text of docs/settings.md) with its settings block written anew from the code.

    The block, between :data:`PAGE_BEGIN` and :data:`PAGE_END`, is what ``vprfuse config --defaults`` prints
    (:func:`settings_document`) less its first line, which names the version, as a fenced TOML block.

    Raises
    ------
    ValueError
        ``page`` lacks one of the two marker lines.
    """
    head, begin, rest = page.partition(PAGE_BEGIN)
    _, end, tail = rest.partition(PAGE_END)
    if not (begin and end):
        raise ValueError(f"settings_page: the page needs the lines {PAGE_BEGIN!r} and {PAGE_END!r}")
    body = settings_document().split("\n", 1)[1]
    return f"{head}{PAGE_BEGIN}\n```toml\n{body}```\n{PAGE_END}{tail}"


def refresh_settings_page(path: str | os.PathLike[str] = "docs/settings.md") -> bool:
    """Write the settings block of the page at ``path`` anew (:func:`settings_page`); whether it changed.

    For a maintainer who added or changed a setting: ``python -c "from vprfuse.app.settings_doc import
    refresh_settings_page as r; r()"`` from the repository root.
    """
    path = Path(path)
    old = path.read_text()
    new = settings_page(old)
    if new != old:
        with atomic_file(path) as tmp:
            tmp.write_text(new)
    return new != old
