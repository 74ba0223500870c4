"""Atomic writes of result files: a crash or an error never leaves a half-written file behind.

Every writer goes through :func:`atomic_path`: the content is written to a
temporary file beside the target (same directory, so the final
``os.replace`` is atomic on one file system) and replaces the target only when
writing succeeded; on failure the temporary file is removed and an existing
target is left as it was.
"""

from __future__ import annotations

import csv
import json
import os
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "atomic_path",
    "json_default",
    "save_figure_atomic",
    "write_csv_atomic",
    "write_json_atomic",
    "write_text_atomic",
]


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` that replaces ``path`` when the block succeeds.

    The temporary file is hidden (``.{stem}.XXXX{suffix}``) and keeps the target's
    suffix, so writers that pick a format by suffix (``model.save``, ``savefig``)
    write the right one. Missing parent directories are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def json_default(o: Any) -> Any:
    """``json.dumps``'s ``default`` for numpy scalars and arrays and for paths; ``TypeError`` otherwise."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"cannot serialise {type(o).__name__} as JSON")


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path: str | Path, data: Any) -> None:
    """``data`` as indented JSON (numpy values and paths allowed), with a final newline."""
    write_text_atomic(path, json.dumps(data, indent=2, default=json_default) + "\n")


def write_csv_atomic(path: str | Path, rows: Sequence[dict[str, Any]]) -> None:
    """``rows`` as CSV with a header of the first row's keys (an empty file's header is empty)."""
    fields = list(rows[0]) if rows else []
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _plain(v) for k, v in row.items()})


def _plain(v: Any) -> Any:
    return json_default(v) if isinstance(v, (np.generic, np.ndarray)) else v


def save_figure_atomic(fig: Any, path: str | Path, **kwargs: Any) -> None:
    """``fig.savefig(path, **kwargs)`` (a matplotlib figure), atomically; the format follows the suffix."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **kwargs)
