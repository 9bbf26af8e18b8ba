"""Layers: no module of the library imports a layer above its own.

The library is six layers, lowest first:

- ``ris_jax.envs`` (the ``envs/`` folder): the environments; imports no other part of ``ris_jax``;
- ``ris_jax.core``: the maths (weights, losses, natural gradient, networks, distributions, statistics);
- ``ris_jax.learners``: configs, the learner type and loop, the RIS learner, the baselines, the registry;
- ``ris_jax.run``: the grid runner, the store, policy files, live metrics, progress, provenance, command lines;
- ``ris_jax.studies``: the sweep and its report, the comparison, the paper's experiments, analysis, figures;
- ``ris_jax.commands``: the command lines (``ris-jax-sweep`` and the rest; the thin scripts of ``experiments/``).

A module may import its own layer and the layers below it. ``ris_jax/__init__.py`` (the public names) sits
above every layer: no layer imports it. Imports are read from the source with ``ast`` (those inside functions
too), so nothing is imported. Nothing in the repository imports a bare ``envs``: that name is the user's.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("envs", "core", "learners", "run", "studies", "commands")
PUBLIC = len(LAYERS)
"""The layer index of ``ris_jax`` itself: above every layer."""


def _modules() -> dict[str, Path]:
    """``{module name: source file}`` of the library, ``envs/`` under its import name ``ris_jax.envs``."""
    modules = {}
    for package, folder in (("ris_jax", ROOT / "ris_jax"), ("ris_jax.envs", ROOT / "envs")):
        for path in folder.rglob("*.py"):
            parts = path.relative_to(folder).with_suffix("").parts
            modules[".".join((package, *parts)).removesuffix(".__init__")] = path
    return modules


MODULES = _modules()


def imported_modules(source: str, module: str, is_package: bool = False) -> set[str]:
    """The modules that ``source`` (the text of module ``module``) imports; ``from a import b`` is ``a.b``
    where that is a module of the library, else ``a``."""
    package = module if is_package else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}".rstrip(".")
            found.update(f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names)
    return found


def layer(module: str) -> int | None:
    """The index in ``LAYERS`` of a library module, ``PUBLIC`` for ``ris_jax`` itself, None outside it."""
    parts = module.split(".")
    if parts[0] != "ris_jax":
        return None
    return PUBLIC if len(parts) == 1 else LAYERS.index(parts[1])


def upward_imports(source: str, module: str, is_package: bool = False) -> list[str]:
    """``"module -> imported"`` for each import of ``source`` from a layer above ``module``'s."""
    own = layer(module)
    return [
        f"{module} -> {name}"
        for name in sorted(imported_modules(source, module, is_package))
        if (layer(name) or 0) > own
    ]


def test_every_module_lies_in_a_layer():
    outside = [m for m in MODULES if m != "ris_jax" and m.split(".")[1] not in LAYERS]
    assert outside == [], f"modules outside the layers {LAYERS}: {outside}"


def test_no_module_imports_a_layer_above_its_own():
    upward = [
        line
        for module, path in sorted(MODULES.items())
        if module != "ris_jax"
        for line in upward_imports(path.read_text(), module, path.name == "__init__.py")
    ]
    assert upward == []


def test_an_upward_import_is_found_in_every_spelling():
    source = (
        "from ris_jax.run import grid\n"
        "def f():\n    import ris_jax.studies.sweep\n"
        "from ris_jax import TrainConfig\n"
        "from ..learners import loop\n"
        "from ris_jax.core import weights\n"
        "from ris_jax import envs\n"
        "from ris_jax.commands import common\n"
    )
    assert upward_imports(source, "ris_jax.core.losses") == [
        "ris_jax.core.losses -> ris_jax",
        "ris_jax.core.losses -> ris_jax.commands.common",
        "ris_jax.core.losses -> ris_jax.learners.loop",
        "ris_jax.core.losses -> ris_jax.run.grid",
        "ris_jax.core.losses -> ris_jax.studies.sweep",
    ]
    assert upward_imports("from ris_jax.commands import common\n", "ris_jax.studies.sweep") == [
        "ris_jax.studies.sweep -> ris_jax.commands.common"
    ]
    assert upward_imports("from ris_jax.core import policies\n", "ris_jax.envs.core") == [
        "ris_jax.envs.core -> ris_jax.core.policies"
    ]


def test_nothing_imports_the_bare_name_envs():
    folders = ("ris_jax", "envs", "experiments", "benchmarks", "examples", "tests", "docs/tables")
    bare = [
        f"{path.relative_to(ROOT)} imports {name}"
        for folder in folders
        for path in sorted((ROOT / folder).rglob("*.py"))
        for name in sorted(imported_modules(path.read_text(), "script"))
        if name.split(".")[0] == "envs"
    ]
    assert bare == []


def test_the_scripts_of_experiments_are_thin_and_run_the_commands():
    """Each script of ``experiments/`` runs one entry point of ``ris_jax.commands.entry`` and imports nothing else
    (its code lives in the package, the top layer), and every command has its script."""
    from ris_jax.commands import entry

    scripts = sorted((ROOT / "experiments").glob("*.py"))
    assert {path.stem for path in scripts} == set(entry.COMMANDS.values())
    for path in scripts:
        assert imported_modules(path.read_text(), "script") == {"ris_jax.commands.entry"}, path.name
        assert len(path.read_text().splitlines()) < 200, path.name
