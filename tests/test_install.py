"""The installed package: ``envs/`` is ``ris_jax.envs``, and a user's own ``envs`` package is left alone.

The wheel is built from a copy of the sources (``uv build``, so the checkout gets no ``build/``), installed
into a clean venv at the versions of ``uv.lock`` (from uv's cache, so it links rather than downloads), and
run in a user project that has its own ``envs/__init__.py``: the user's ``envs`` and ``ris_jax.envs`` import
side by side, a built-in environment steps, the code version is the checkout's, and ``examples/custom_env.py``
trains the user's environment.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from ris_jax.run import provenance

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_FOLDERS = {"ris_jax": ROOT / "ris_jax", "ris_jax.envs": ROOT / "envs"}
"""Where each installed package's sources are in the checkout."""

USER_CHECK = """
import sys
import jax
import envs
import ris_jax
from ris_jax import envs as ris_envs

assert envs.NAME == "the user's envs", envs.__file__
assert ris_jax.__file__.startswith(sys.prefix) and ris_envs.__file__.startswith(sys.prefix), ris_envs.__file__
env, params = ris_envs.make("CartPole-v1")
obs, state = env.reset(jax.random.PRNGKey(0), params)
obs, state, reward, terminated, truncated, info = env.step(jax.random.PRNGKey(1), state, 1, params)
assert obs.shape == (4,) and float(reward) == 1.0
from ris_jax.run.provenance import code_version
print("side by side", code_version())
"""


def _packages() -> set[str]:
    """Every package of the checkout under its installed name (each folder with an ``__init__.py``)."""
    return {
        ".".join((name, *init.parent.relative_to(folder).parts))
        for name, folder in PACKAGE_FOLDERS.items()
        for init in folder.rglob("__init__.py")
    }


def test_pyproject_names_every_package_and_installs_envs_as_ris_jax_envs():
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert sorted(setuptools["packages"]) == sorted(_packages())
    assert setuptools["package-dir"] == {"ris_jax.envs": "envs"}


def _uv() -> str:
    uv = ROOT / ".tools" / "bin" / "uv"  # the Makefile's pinned uv
    found = str(uv) if uv.exists() else shutil.which("uv")
    if found is None:
        pytest.skip("needs uv (make venv installs it into .tools/)")
    return found


def _run(args: list[str], cwd: Path, env: dict[str, str]) -> str:
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{args[:3]} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


@pytest.mark.slow
def test_wheel_installs_ris_jax_envs_beside_a_users_own_envs_package(tmp_path):
    uv = _uv()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "UV_PROJECT_ENVIRONMENT")}
    source = tmp_path / "source"
    source.mkdir()
    shutil.copy(ROOT / "pyproject.toml", source)
    shutil.copy(ROOT / "README.md", source)
    for folder in ("ris_jax", "envs"):
        shutil.copytree(ROOT / folder, source / folder, ignore=shutil.ignore_patterns("__pycache__"))
    _run([uv, "build", "--wheel", "--quiet", "--out-dir", str(tmp_path / "dist"), str(source)], tmp_path, env)
    (wheel,) = (tmp_path / "dist").glob("*.whl")

    in_wheel = {name for name in zipfile.ZipFile(wheel).namelist() if name.endswith(".py")}
    expected = {
        Path(*package.split("."), path.relative_to(folder)).as_posix()
        for package, folder in PACKAGE_FOLDERS.items()
        for path in folder.rglob("*.py")
    }
    assert in_wheel == expected  # every source file, envs/ under ris_jax/envs/ and nowhere else

    constraints = tmp_path / "constraints.txt"
    export = [uv, "export", "--project", str(ROOT), "--frozen", "--no-hashes", "--no-emit-project", "--quiet"]
    _run([*export, "--output-file", str(constraints)], tmp_path, env)
    venv = tmp_path / "venv"
    _run([uv, "venv", "--quiet", "--python", sys.executable, str(venv)], tmp_path, env)
    python = str(venv / "bin" / "python")
    _run([uv, "pip", "install", "--quiet", "--python", python, "-c", str(constraints), str(wheel)], tmp_path, env)

    project = tmp_path / "project"
    (project / "envs").mkdir(parents=True)
    (project / "envs" / "__init__.py").write_text('NAME = "the user\'s envs"\n')
    shutil.copy(ROOT / "examples" / "custom_env.py", project)
    # the installed sources have the checkout's code version: saved results are reused across the two
    assert _run([python, "-c", USER_CHECK], project, env).split() == ["side", "by", "side", provenance.code_version()]
    trained = _run([python, "custom_env.py", "--total-steps", "800", "--num-logs", "2"], project, env)
    assert trained.count("final evaluation return per seed") == 2
