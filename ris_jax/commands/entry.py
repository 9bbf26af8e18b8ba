"""The entry points of the installed commands (``[project.scripts]``) and of the scripts of ``experiments/``.

Each runs one module of ``ris_jax.commands`` through ``run``: signals and the cached ``--help`` first (and, for a
command that runs grids, joining the other processes of its run), then the module (and JAX) is imported and its
``main()`` runs.
"""

from __future__ import annotations

import importlib
from typing import NoReturn

COMMANDS = {
    "ris-jax-sweep": "sweep_beta",
    "ris-jax-evaluate": "evaluate",
    "ris-jax-compare": "compare",
    "ris-jax-gap-factor": "gap_factor",
    "ris-jax-stable-learning": "stable_learning",
    "ris-jax-regime-map": "regime_map",
    "ris-jax-q-estimators": "q_estimators",
    "ris-jax-variance-vs-beta": "variance_vs_beta",
}
"""``{installed command: its module in ris_jax.commands}``; pyproject.toml's ``[project.scripts]`` names the
entry point below of each (tests/test_install.py checks that they agree)."""

GRID_COMMANDS = frozenset({"sweep_beta", "compare", "gap_factor", "stable_learning", "regime_map"})
"""The modules whose commands run grids, over several processes if told (``ris_jax.run.processes``): ``run`` joins
the others of the run in ``common.start``, before the module's imports touch a device."""


def run(module: str) -> NoReturn:
    """Runs the command of ``ris_jax.commands.<module>`` as its command line: ``common.start`` first, then its
    ``main()``; exits with its status (``common.exit_with``). A grid command (``GRID_COMMANDS``) joins the other
    processes of its run first (``common.join_processes``; not for ``--help``)."""
    from ris_jax.commands import common

    common.start(module, processes=module in GRID_COMMANDS)
    common.exit_with(importlib.import_module(f"ris_jax.commands.{module}").main())


def sweep() -> NoReturn:
    run("sweep_beta")


def evaluate() -> NoReturn:
    run("evaluate")


def compare() -> NoReturn:
    run("compare")


def gap_factor() -> NoReturn:
    run("gap_factor")


def stable_learning() -> NoReturn:
    run("stable_learning")


def regime_map() -> NoReturn:
    run("regime_map")


def q_estimators() -> NoReturn:
    run("q_estimators")


def variance_vs_beta() -> NoReturn:
    run("variance_vs_beta")
