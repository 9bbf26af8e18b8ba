"""Where the stored results are (``docs/results/``, the markdown pages with generated blocks) and how their
files are read. Paths are looked up here at call time, so a test can point ``DATA`` or a page elsewhere."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]

RESULTS_MD = ROOT / "docs" / "RESULTS.md"
USAGE_MD = ROOT / "docs" / "USAGE.md"
BENCHMARKS_MD = ROOT / "BENCHMARKS.md"
DATA = ROOT / "docs" / "results"


def rel(path: Path) -> str:
    """``path`` relative to ``docs/``, as RESULTS.md links it."""
    return path.relative_to(ROOT / "docs").as_posix()


def repo_path(path: Path) -> str:
    """``path`` relative to the repository root, as a command line run there names it."""
    return path.relative_to(ROOT).as_posix()


def config(folder: Path) -> dict[str, Any]:
    """The ``config.json`` of a stored run."""
    return json.loads((folder / "config.json").read_text())


def count(cfg: dict[str, Any]) -> int:
    """Simulations per grid point: ``sims`` in config.json files written before the generated CLI, ``seeds`` after."""
    return int(cfg["sims"] if "sims" in cfg else cfg["seeds"])


def key_seed(cfg: dict[str, Any]) -> int:
    """The PRNG seed: ``seed`` before the generated CLI, ``key_seed`` after."""
    return int(cfg["seed"] if "seed" in cfg else cfg["key_seed"])


def read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a stored CSV, as dicts of strings."""
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))
