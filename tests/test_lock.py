"""The lock: uv.lock agrees with pyproject.toml, and this environment was installed from it.

`make` installs with `uv sync --locked`, which already refuses a stale lock;
these tests say the same from inside the suite, for both Python forks the lock
carries (3.11 here, 3.12 on the GPU machines), and check what is imported.
"""

from __future__ import annotations

import importlib.metadata
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCK = tomllib.loads((ROOT / "uv.lock").read_text())
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
UV = ROOT / ".tools" / "bin" / "uv"


def _name(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def _markers(python: str) -> dict[str, str]:
    return {**default_environment(), "python_version": python, "python_full_version": f"{python}.0"}


def _locked_versions(python: str) -> dict[str, Version]:
    """Version of each locked package on ``python`` (the lock forks some packages by Python version)."""
    versions: dict[str, Version] = {}
    env = _markers(python)
    for package in LOCK["package"]:
        forks = package.get("resolution-markers")
        if forks and not any(Requirement(f"x; {fork}").marker.evaluate(env) for fork in forks):
            continue
        versions[_name(package["name"])] = Version(package["version"])
    return versions


def _requirements(extras: tuple[str, ...] | None = None) -> list[Requirement]:
    """The project's requirements plus those of ``extras`` (default: every optional extra)."""
    groups = PROJECT.get("optional-dependencies", {})
    names = groups if extras is None else extras
    return [Requirement(r) for r in PROJECT["dependencies"] + [r for name in names for r in groups[name]]]


@pytest.mark.parametrize("python", ["3.11", "3.12"])
def test_every_requirement_is_locked_within_its_range(python):
    locked = _locked_versions(python)
    env = _markers(python)
    for requirement in _requirements():
        if requirement.marker is not None and not requirement.marker.evaluate(env):
            continue
        name = _name(requirement.name)
        assert name in locked, f"{requirement.name} is required by pyproject.toml but not in uv.lock (run make lock)"
        assert requirement.specifier.contains(locked[name], prereleases=True), (
            f"uv.lock has {name} {locked[name]} on Python {python}, outside pyproject.toml's {requirement.specifier}"
        )


def test_lock_is_current_for_pyproject():
    """`uv lock --check`: fails when pyproject.toml changed and uv.lock was not refreshed."""
    assert UV.exists(), f"{UV} is missing: the suite is run through `make test`, which installs it"
    env = {**os.environ, "UV_PYTHON_DOWNLOADS": "never"}
    done = subprocess.run([str(UV), "lock", "--check", "--offline"], cwd=ROOT, capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr


@pytest.mark.skipif(
    Path(sys.prefix).resolve() != (ROOT / ".venv").resolve(),
    reason="only the project's .venv is installed from uv.lock",
)
def test_this_environment_is_the_lock():
    """Every locked package this Python needs is installed at exactly its locked version, and nothing unlocked is."""
    python = f"{sys.version_info.major}.{sys.version_info.minor}"
    locked = _locked_versions(python)
    installed = {_name(d.metadata["Name"]): Version(d.version) for d in importlib.metadata.distributions()}
    wrong = {
        name: (str(installed[name]), str(v)) for name, v in locked.items() if name in installed and installed[name] != v
    }
    assert not wrong, f"installed vs locked versions differ: {wrong}"
    unlocked = sorted(set(installed) - set(locked))
    assert not unlocked, f"installed but not in uv.lock: {unlocked}"
    for requirement in _requirements(extras=("test",)):  # what `make` installs (`--extra test`)
        if requirement.marker is None or requirement.marker.evaluate():
            assert _name(requirement.name) in installed, f"{requirement.name} is not installed"
