"""Where a result came from: the code version, the git commit and the package versions.

- ``code_version()``: a hash of the source files that compute results (the
  ``ris_jax`` and ``ris_jax.envs`` packages, wherever they are installed). The store puts it into every fingerprint
  (``ris_jax.run.store.fingerprint_text``), so saved runs are reused only by the
  code that made them: a changed learner, environment or statistic recomputes
  instead of mixing outputs of older code with newer ones.
- ``git_commit()``: the checkout's commit and whether tracked files differ from it.
- ``package_versions()``: the installed versions of the packages results depend on.
- ``machine()``: the CPU model, the instruction set XLA's CPU code was compiled
  for, and the accelerator: float results differ in the last bits between
  instruction sets (docs/RELIABILITY.md, "Reproducibility").
- ``provenance()``: all of these plus the command line and the time, for a
  result folder's ``config.json``.
"""

from __future__ import annotations

import datetime
import functools
import hashlib
import importlib.metadata
import importlib.util
import os
import platform
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[2]
SOURCE_PACKAGES = ("ris_jax", "ris_jax.envs")
"""The packages whose ``.py`` files make up the code version."""

PACKAGES = ("jax", "jaxlib", "numpy", "scipy", "flax", "optax", "chex", "gymnasium", "brax", "mujoco", "mujoco-mjx")
"""The installed packages whose versions a ``config.json`` records."""


def source_folders() -> dict[str, Path]:
    """``{package: folder}`` of ``SOURCE_PACKAGES`` as imported (a checkout's ``envs/`` is ``ris_jax.envs``)."""
    return {package: Path(importlib.util.find_spec(package).origin).parent for package in SOURCE_PACKAGES}


@functools.cache
def code_version() -> str:
    """16 hex digits of the SHA-256 over the installed path and bytes of every source file (sorted by path).

    A file's path is the one it has in an installed wheel (``ris_jax/envs/core.py``), so a checkout, an
    editable install and a wheel of the same sources have one version. Computed once per process: a run's
    saved files carry the version of the code it imported, even if files change while it runs.
    """
    files = {}
    for package, folder in source_folders().items():
        for path in folder.rglob("*.py"):
            files[Path(*package.split("."), path.relative_to(folder)).as_posix()] = path
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0")
        digest.update(files[name].read_bytes() + b"\0")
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


XLA_CPU_ISAS = ("SSE4_2", "AVX", "AVX2", "AVX512", "AVX512_VNNI", "AVX512_BF16", "AMX")
"""The values of XLA's ``--xla_cpu_max_isa`` flag, lowest first."""

_ISA_CPU_FLAG = {"SSE4_2": "sse4_2", "AVX": "avx", "AVX2": "avx2", "AVX512": "avx512f"}
_ISA_CPU_FLAG.update({"AVX512_VNNI": "avx512_vnni", "AVX512_BF16": "avx512_bf16", "AMX": "amx_tile"})


def _cpuinfo() -> tuple[str | None, set[str]]:
    """The CPU's model name and feature flags from /proc/cpuinfo (None and no flags where it is missing)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None, set()
    model = re.search(r"^model name\s*:\s*(.+)$", text, re.MULTILINE)
    flags = re.search(r"^flags\s*:\s*(.+)$", text, re.MULTILINE)
    return (model.group(1).strip() if model else None), set(flags.group(1).split() if flags else ())


def xla_cpu_isa(cpu_flags: set[str], xla_flags: str) -> str | None:
    """The instruction set XLA compiles CPU code for: the best the CPU has, capped by ``--xla_cpu_max_isa``.

    None on a CPU that has none of ``XLA_CPU_ISAS`` (not x86-64).
    """
    supported = [isa for isa in XLA_CPU_ISAS if _ISA_CPU_FLAG[isa] in cpu_flags]
    # The ISAs build on each other: the best one is the last of an unbroken prefix.
    best = None
    for isa in XLA_CPU_ISAS:
        if isa not in supported:
            break
        best = isa
    cap = re.search(r"--xla_cpu_max_isa=(\w+)", xla_flags)
    if best is not None and cap and cap.group(1).upper() in XLA_CPU_ISAS:
        best = XLA_CPU_ISAS[min(XLA_CPU_ISAS.index(best), XLA_CPU_ISAS.index(cap.group(1).upper()))]
    return best


def machine() -> dict[str, Any]:
    """``{"cpu", "cpu_count", "xla_flags", "xla_cpu_isa", "accelerator"}`` of this process's machine.

    ``accelerator`` is the first JAX device's kind, or None when JAX runs on the CPU.
    """
    import jax

    model, flags = _cpuinfo()
    xla_flags = os.environ.get("XLA_FLAGS", "")
    device = jax.devices()[0]
    return {
        "cpu": model or platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "xla_flags": xla_flags or None,
        "xla_cpu_isa": xla_cpu_isa(flags, xla_flags),
        "accelerator": None if device.platform == "cpu" else device.device_kind,
    }


def provenance() -> dict[str, Any]:
    """The command line, UTC time, Python, platform, machine, package versions, git commit, code version, JAX devices."""
    import jax

    return {
        "argv": list(sys.argv),
        "utc_time": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": machine(),
        "packages": package_versions(),
        "git": git_commit(),
        "code_version": code_version(),
        "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }


__all__ = [
    "PACKAGES",
    "SOURCE_PACKAGES",
    "XLA_CPU_ISAS",
    "code_version",
    "git_commit",
    "machine",
    "package_versions",
    "provenance",
    "source_folders",
    "xla_cpu_isa",
]
