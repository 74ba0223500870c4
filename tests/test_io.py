"""Atomic result files (agents.io): a failed write leaves neither a file nor a temporary file."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from agents.io import atomic_path, write_csv_atomic, write_json_atomic, write_text_atomic


def test_json_with_numpy_values_round_trips(tmp_path):
    path = tmp_path / "sub" / "r.json"  # the missing directory is created
    write_json_atomic(path, {"a": np.float64(1.5), "b": np.arange(3), "c": np.int32(7), "d": tmp_path})
    assert json.loads(path.read_text()) == {"a": 1.5, "b": [0, 1, 2], "c": 7, "d": str(tmp_path)}
    assert path.read_text().endswith("\n")
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]


def test_csv_rows(tmp_path):
    path = tmp_path / "r.csv"
    write_csv_atomic(path, [{"x": np.float32(0.25), "y": "a"}, {"x": 2, "y": "b"}])
    with open(path, newline="") as f:
        assert list(csv.DictReader(f)) == [{"x": "0.25", "y": "a"}, {"x": "2", "y": "b"}]


def test_a_failing_write_leaves_no_file_and_no_temporary_file(tmp_path):
    path = tmp_path / "r.csv"
    with pytest.raises(ValueError, match="fields not in fieldnames"):
        write_csv_atomic(path, [{"x": 1}, {"x": 2, "extra": 3}])  # fails after the first row is written
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(TypeError, match="cannot serialise"):
        write_json_atomic(tmp_path / "r.json", {"x": object()})
    assert list(tmp_path.iterdir()) == []


def test_a_failing_write_keeps_the_previous_file(tmp_path):
    path = tmp_path / "model.zip"
    write_text_atomic(path, "old")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".zip" and tmp.name.startswith(".model.")
        tmp.write_text("half")
        raise RuntimeError("crash")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["model.zip"]
