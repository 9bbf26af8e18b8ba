"""The entry points of the installed commands (``[project.scripts]``) and of the scripts of ``experiments/``.

Each runs one module of ``ris_jax.commands`` through ``run``: signals and the cached ``--help`` first (and, for a
command that runs grids, joining the other processes of its run), then the module (and JAX) is imported and its
``main()`` runs.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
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


def _entry_point(module: str) -> Callable[[], NoReturn]:
    """The entry point of ``module``'s command: ``run(module)``."""

    def entry_point() -> NoReturn:
        run(module)

    entry_point.__name__ = entry_point.__qualname__ = module
    return entry_point


sweep = _entry_point("sweep_beta")
evaluate = _entry_point("evaluate")
compare = _entry_point("compare")
gap_factor = _entry_point("gap_factor")
stable_learning = _entry_point("stable_learning")
regime_map = _entry_point("regime_map")
q_estimators = _entry_point("q_estimators")
variance_vs_beta = _entry_point("variance_vs_beta")
