"""A comparison's artefacts: the files a run writes, the lockfile, and publishing them.

``python -m experiments.compare`` writes into its output directory every number behind its
tables and figures (:data:`RESULT_FILES`), with the bootstrap intervals already computed, so that
``python -m experiments.compare --from-results DIR`` rebuilds ``comparison.md`` and the figures
from them alone (no episode run, no bootstrap redrawn: byte for byte the same Markdown).
:func:`publish` copies those files, each training run's ``config.json`` and validation curve, and
the trained models up to a size cap into a directory to commit (``docs/results/``), with a
``requirements-lock.txt`` of the installed distributions (:func:`lock_lines`) and a
``manifest.json`` that lists what was copied and which models were left out.
"""

from __future__ import annotations

import json
import shutil
from importlib import metadata
from pathlib import Path
from typing import Any

from agents.io import write_json_atomic, write_text_atomic

#: The data files of a comparison (``--from-results`` reads them; :func:`publish` copies them).
RESULT_FILES = (
    "comparison.json",
    "comparison.csv",
    "comparison.md",
    "paired.json",
    "conditions.json",
    "episodes.csv",
    "training.json",
    "profiles.json",
    "trajectories.json",
    "requirements-lock.txt",
)
#: The figures of a comparison (rebuilt by ``--from-results``; copied by :func:`publish`).
FIGURES = (
    "iqm.png",
    "mean.png",
    "cvar10.png",
    "performance_profiles.png",
    "learning_curves.png",
    "trajectories.png",
)
#: Of each training run: always copied (small) / copied while the models' total fits the cap.
RUN_RECORDS = ("config.json", "evaluations.npz")
MODEL_FILES = ("model.zip", "vecnormalize.pkl")
#: :func:`publish`'s default cap on the copied models' total size, bytes.
MODEL_CAP_BYTES = 5_000_000


def lock_lines() -> list[str]:
    """``name==version`` of every installed distribution (``importlib.metadata``), sorted by name."""
    found: dict[str, str] = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"]
        if name:
            found.setdefault(name.lower().replace("_", "-"), dist.version)
    return [f"{n}=={v}" for n, v in sorted(found.items())]


def write_lockfile(path: str | Path) -> None:
    """A pip requirements file pinning the installed distributions (``pip install -r PATH``)."""
    head = "# The Python distributions installed when this comparison ran (importlib.metadata).\n"
    write_text_atomic(path, head + "\n".join(lock_lines()) + "\n")


def missing_files(directory: str | Path) -> list[str]:
    """The :data:`RESULT_FILES` ``--from-results`` needs that ``directory`` lacks."""
    d = Path(directory)
    needed = [
        f for f in RESULT_FILES if f not in ("comparison.md", "comparison.csv", "requirements-lock.txt")
    ]
    return [f for f in needed if not (d / f).is_file()]


def load_results(directory: str | Path) -> dict[str, Any]:
    """The JSON files of a comparison in ``directory``, by stem (``comparison``, ``paired``, ...).

    Raises ``ValueError`` naming the missing files (a run of an older version writes no
    ``profiles.json`` / ``trajectories.json``: run it again)."""
    d = Path(directory)
    missing = missing_files(d)
    if missing:
        raise ValueError(f"--from-results {d}: missing {missing}; a comparison run writes them all")
    stems = ("comparison", "paired", "conditions", "training", "profiles", "trajectories")
    return {s: json.loads((d / f"{s}.json").read_text()) for s in stems}


def _run_dirs(runs: list[dict[str, Any]]) -> list[tuple[dict[str, Any], Path]]:
    """Each run and its model directory, seed 0 of every learner first, then seed 1, ... (the order
    in which models are kept under the cap)."""
    ordered = sorted(runs, key=lambda r: (r["seed"], r["policy"]))
    return [(r, Path(r["model_dir"])) for r in ordered]


def publish(source: str | Path, dest: str | Path, model_cap_bytes: int = MODEL_CAP_BYTES) -> dict[str, Any]:
    """Copy the comparison in ``source`` into ``dest`` for committing; returns the manifest.

    ``dest`` receives :data:`RESULT_FILES`, :data:`FIGURES`, ``runs/{policy}/seed{S}/`` with each
    run's :data:`RUN_RECORDS` and, while their total stays within ``model_cap_bytes``, its
    :data:`MODEL_FILES` (seed 0 of every learner first), and ``manifest.json``: the files copied,
    the models' sizes and those left out."""
    if model_cap_bytes < 0:
        raise ValueError(f"model_cap_bytes must be >= 0, got {model_cap_bytes}")
    src, dst = Path(source), Path(dest)
    missing = missing_files(src)
    if missing:
        raise ValueError(f"publish: {src} lacks {missing}; run the comparison first")
    dst.mkdir(parents=True, exist_ok=True)
    copied = []
    for name in RESULT_FILES + FIGURES:
        if (src / name).is_file():
            shutil.copy2(src / name, dst / name)
            copied.append(name)
    runs = json.loads((src / "training.json").read_text())["runs"]
    kept, left_out, total = [], [], 0
    for r, model_dir in _run_dirs(runs):
        rel = Path("runs") / r["policy"] / f"seed{r['seed']}"
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for name in RUN_RECORDS:
            if (model_dir / name).is_file():
                shutil.copy2(model_dir / name, dst / rel / name)
                copied.append(str(rel / name))
        size = sum((model_dir / n).stat().st_size for n in MODEL_FILES if (model_dir / n).is_file())
        entry = {"policy": r["policy"], "seed": r["seed"], "dir": str(rel), "bytes": size}
        if size and total + size <= model_cap_bytes:
            for name in MODEL_FILES:
                shutil.copy2(model_dir / name, dst / rel / name)
            total += size
            kept.append(entry)
        else:
            left_out.append(entry)
    manifest = {"source": str(src), "files": copied, "models": kept, "models_left_out": left_out,
                "models_bytes": total, "model_cap_bytes": model_cap_bytes}  # fmt: skip
    write_json_atomic(dst / "manifest.json", manifest)
    return manifest
