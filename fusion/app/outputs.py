"""Writing results: an output directory that appears whole or not at all, CSV and JSON files."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vprfuse.errors import VprfuseError


def check_new_output(path: str | os.PathLike[str], force: bool = False, what: str = "directory") -> Path:
    """Raise :class:`VprfuseError` when ``path`` exists and ``force`` is not set; callers check before long work."""
    out = Path(path)
    if out.exists() and not force:
        raise VprfuseError(f"{out}: output {what} already exists; choose another --out or pass --force")
    return out


@contextlib.contextmanager
def atomic_output_dir(out_dir: str | os.PathLike[str], force: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling of ``out_dir`` to write into; rename it to ``out_dir`` only on success.

    An interrupted or failed run removes the temporary folder, so ``out_dir`` never holds half-written output.
    An existing ``out_dir`` is an error unless ``force`` (then it is replaced once the new output is complete).
    """
    out = check_new_output(out_dir, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        yield tmp
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _clean(obj: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, NaN/inf to None."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON (NaN becomes null)."""
    path = Path(path)
    path.write_text(json.dumps(_clean(obj), indent=2, sort_keys=False) + "\n")
    return path


def write_csv(path: str | os.PathLike[str], columns: Mapping[str, Sequence[Any] | np.ndarray]) -> Path:
    """Write equal-length columns as a CSV with a header row; floats with 9 significant digits."""
    path = Path(path)
    names = list(columns)
    cols = [np.asarray(columns[k]) for k in names]
    n = len(cols[0]) if cols else 0
    if any(len(c) != n for c in cols):
        raise ValueError("write_csv: columns differ in length")

    def fmt(v: Any) -> str:
        if isinstance(v, (bool, np.bool_)):
            return str(int(v))
        if isinstance(v, (float, np.floating)):
            return "" if not math.isfinite(float(v)) else f"{float(v):.9g}"
        return str(v)

    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(n):
            w.writerow([fmt(c[i]) for c in cols])
    return path


def write_table_csv(path: str | os.PathLike[str], rows: Mapping[str, Mapping[str, Any]], key: str = "policy") -> Path:
    """Write ``{row_name: {column: value}}`` as a CSV with the row name in the first column."""
    cols: list[str] = []
    for r in rows.values():
        cols += [c for c in r if c not in cols]
    table = {key: list(rows)} | {c: [rows[name].get(c, float("nan")) for name in rows] for c in cols}
    return write_csv(path, table)


def markdown_table(
    rows: Mapping[str, Mapping[str, Any]], columns: Sequence[str], key: str = "policy", digits: int = 3
) -> str:
    """Format ``{row_name: {column: value}}`` as a GitHub markdown table."""

    def cell(v: Any) -> str:
        if isinstance(v, (float, np.floating)):
            return "–" if not math.isfinite(float(v)) else f"{float(v):.{digits}f}"
        return str(v)

    lines = ["| " + " | ".join([key, *columns]) + " |", "|" + "---|" * (len(columns) + 1)]
    for name, r in rows.items():
        lines.append("| " + " | ".join([name, *(cell(r.get(c, float("nan"))) for c in columns)]) + " |")
    return "\n".join(lines)
