"""Output writing: a run's folder appears whole or not at all."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vprfuse.errors import VprfuseError
from vprfuse.fileio import MARKER
from vprfuse.fusion.app.outputs import atomic_output_dir, write_csv, write_json
from vprfuse.fusion.evaluation.compare import markdown_table


def test_interrupted_run_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt), atomic_output_dir(out) as tmp:
        (tmp / "frames.csv").write_text("half")
        raise KeyboardInterrupt
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_existing_output_refused_unless_forced_and_replaced_whole(tmp_path):
    out = tmp_path / "run"
    with atomic_output_dir(out) as tmp:
        (tmp / "a.txt").write_text("first")
    with pytest.raises(VprfuseError, match="already exists"), atomic_output_dir(out):
        pass
    with atomic_output_dir(out, force=True) as tmp:
        (tmp / "b.txt").write_text("second")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "b.txt"]


def test_json_and_csv_are_readable_by_other_tools(tmp_path):
    p = write_json(tmp_path / "m.json", {"a": np.float64(1.5), "b": float("nan"), "c": np.arange(3)})
    assert json.loads(p.read_text()) == {"a": 1.5, "b": None, "c": [0, 1, 2]}
    c = write_csv(tmp_path / "f.csv", {"t": [0.0, 0.1], "ok": np.array([True, False]), "e": [float("nan"), 2.0]})
    assert c.read_text().splitlines() == ["t,ok,e", "0.0,1,", "0.1,0,2.0"]
    table = markdown_table({"gated": {"x": 0.5, "y": math.nan}}, ["x", "y"])
    assert table.splitlines()[-1] == "| gated | 0.500 | – |"
