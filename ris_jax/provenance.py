"""Where a result came from: the code version, the git commit and the package versions.

- ``code_version()``: a hash of the source files that compute results (the
  ``ris_jax`` and ``envs`` packages). The store puts it into every fingerprint
  (``ris_jax.store.fingerprint_text``), so saved runs are reused only by the
  code that made them: a changed learner, environment or statistic recomputes
  instead of mixing outputs of older code with newer ones.
- ``git_commit()``: the checkout's commit and whether tracked files differ from it.
- ``package_versions()``: the installed versions of the packages results depend on.
- ``provenance()``: all of these plus the command line and the time, for a
  result folder's ``config.json``.
"""

from __future__ import annotations

import datetime
import functools
import hashlib
import importlib.metadata
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
SOURCE_PACKAGES = ("ris_jax", "envs")
"""Folders under the repository root whose ``.py`` files make up the code version."""

PACKAGES = ("jax", "jaxlib", "numpy", "scipy", "flax", "optax", "chex", "gymnasium", "brax", "mujoco", "mujoco-mjx")
"""The installed packages whose versions a ``config.json`` records."""


@functools.cache
def code_version() -> str:
    """16 hex digits of the SHA-256 over the relative path and bytes of every source file (sorted).

    Computed once per process: a run's saved files carry the version of the
    code it imported, even if files change while it runs.
    """
    digest = hashlib.sha256()
    for package in SOURCE_PACKAGES:
        for path in sorted((REPO_ROOT / package).rglob("*.py")):
            digest.update(path.relative_to(REPO_ROOT).as_posix().encode() + b"\0")
            digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def git_commit(root: Path = REPO_ROOT) -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}``: HEAD of ``root`` and whether tracked files differ.

    None values when ``root`` is no git checkout or git is missing (an installed copy).
    """
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=30
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
            timeout=30,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": bool(status.strip())}


def package_versions(names: tuple[str, ...] = PACKAGES) -> dict[str, str | None]:
    """``{name: installed version}`` (None for a package that is not installed)."""
    versions: dict[str, str | None] = {}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def provenance() -> dict[str, Any]:
    """The command line, UTC time, Python, platform, package versions, git commit, code version, JAX devices."""
    import jax

    return {
        "argv": list(sys.argv),
        "utc_time": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "packages": package_versions(),
        "git": git_commit(),
        "code_version": code_version(),
        "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }


__all__ = ["PACKAGES", "SOURCE_PACKAGES", "code_version", "git_commit", "package_versions", "provenance"]
