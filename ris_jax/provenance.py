"""What a result was made by: the command line, the package versions, the git commit, the machine.

``run_record()`` is the part of every ``config.json`` that says how to redo a
result besides its configuration.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import platform
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

__all__ = ["git_commit", "package_versions", "run_record"]

_REPOSITORY = Path(__file__).resolve().parents[1]


def package_versions() -> dict[str, str | None]:
    """``{distribution: installed version}`` of ris-jax, each of its dependencies and jaxlib (None: not installed)."""
    names = ["ris-jax", "jaxlib"]
    try:
        requirements = importlib.metadata.requires("ris-jax") or []
    except importlib.metadata.PackageNotFoundError:  # running from a checkout that was never installed
        requirements = []
    # The project's own dependencies; the extras (test, lint, ...) are not what produced a result.
    names += [re.match(r"[A-Za-z0-9_.\-]+", r).group(0) for r in requirements if "extra ==" not in r]
    versions = {}
    for name in dict.fromkeys(names):
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def git_commit() -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the checkout this package was imported from.

    ``dirty`` is True when tracked files differ from the commit (the result is then
    not exactly that commit's); both are None outside a git checkout or without git.
    """

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", "-C", str(_REPOSITORY), *args], capture_output=True, text=True, timeout=10, check=True
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip()

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def run_record(argv: list[str] | None = None) -> dict[str, Any]:
    """The command line (``sys.argv`` unless given), the UTC time, Python, the package versions, the git
    commit, the JAX backend and devices: JSON-ready."""
    import jax

    return {
        "argv": list(sys.argv if argv is None else argv),
        "utc_time": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "packages": package_versions(),
        "git": git_commit(),
        "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }
