"""Download the locked wheels for an offline GPU machine (CPython 3.12, Linux x86-64).

The GPU machines have no network. This script resolves, from ``uv.lock``
alone, the exact version of every runtime package for CPython 3.12 on
manylinux x86-64 (the lock forks at 3.12: jax 0.11 there, 0.10 on 3.11), and
downloads those wheels into ``.whl/`` with ``pip download --no-deps
--only-binary=:all:``. ``benchmarks/gpu_setup.sh`` installs them there.

Packages the GPU image already has at exactly the locked version need not
travel (the carried tree is limited in size): pass the image's ``pip freeze``
with ``--image-freeze``. jax and jaxlib never travel: the image's CUDA build
is used, and ``gpu_setup.sh`` fails unless its version equals the lock's.

    make gpu-wheels                                   # everything but jax/jaxlib
    .venv/bin/python benchmarks/gpu_wheels.py --image-freeze docs/results/gpu/2026-12-16/image_freeze.txt
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
UV = ROOT / ".tools" / "bin" / "uv"
# uv-made venvs have no pip; the tools venv that holds uv has one.
PIP_PYTHON = ROOT / ".tools" / "bin" / "python"

# The marker environment of the GPU machines' interpreter.
GPU_MARKERS = {
    "python_version": "3.12",
    "python_full_version": "3.12.3",
    "implementation_name": "cpython",
    "platform_python_implementation": "CPython",
    "sys_platform": "linux",
    "platform_system": "Linux",
    "platform_machine": "x86_64",
    "os_name": "posix",
}
PLATFORMS = [f"manylinux_2_{n}_x86_64" for n in (17, 24, 27, 28, 31, 34, 35)] + ["manylinux2014_x86_64"]
# The image's own CUDA build of these is used; they must equal the lock.
FROM_IMAGE = ("jax", "jaxlib")


def locked_pins(extras: list[str]) -> dict[str, str]:
    """``{name: version}`` of every package uv.lock installs on the GPU machine's Python."""
    command = [str(UV), "export", "--frozen", "--no-hashes", "--no-emit-project", "--no-header", "--no-annotate"]
    command += [f"--extra={extra}" for extra in extras]
    exported = subprocess.run(command, cwd=ROOT, check=True, capture_output=True, text=True).stdout
    pins = {}
    for line in exported.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", "-")):
            continue
        requirement = Requirement(line)
        if requirement.marker is None or requirement.marker.evaluate(GPU_MARKERS):
            (spec,) = requirement.specifier
            pins[requirement.name.lower()] = spec.version
    return pins


def image_versions(freeze: Path) -> dict[str, str]:
    """``{name: version}`` of a ``pip freeze`` listing (``name==version`` lines)."""
    versions = {}
    for line in freeze.read_text().splitlines():
        if "==" in line:
            name, version = line.split("==", 1)
            versions[name.strip().lower().replace("_", "-")] = version.strip()
    return versions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dest", type=Path, default=ROOT / ".whl", help="folder for the wheels (default .whl/)")
    parser.add_argument(
        "--image-freeze", type=Path, help="the GPU image's `pip freeze`: skip what it has at the locked version"
    )
    parser.add_argument(
        "--extra", action="append", default=[], help="also the packages of this optional extra (e.g. test)"
    )
    args = parser.parse_args()
    if not UV.exists():
        sys.exit(f"error: {UV} is missing; run `make venv` first")

    pins = locked_pins(args.extra)
    have = image_versions(args.image_freeze) if args.image_freeze else {}
    wanted = {
        name: version
        for name, version in sorted(pins.items())
        if name not in FROM_IMAGE and have.get(name.replace("_", "-")) != version
    }
    args.dest.mkdir(parents=True, exist_ok=True)
    (args.dest / "locked-gpu.txt").write_text("".join(f"{n}=={v}\n" for n, v in sorted(pins.items())))
    command = [str(PIP_PYTHON), "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:"]
    command += ["--python-version", "3.12", "--implementation", "cp", "--dest", str(args.dest)]
    for platform in PLATFORMS:
        command += ["--platform", platform]
    subprocess.run(command + [f"{n}=={v}" for n, v in wanted.items()], check=True)
    size = sum(p.stat().st_size for p in args.dest.glob("*.whl"))
    skipped = len(pins) - len(wanted)
    print(
        f"{len(wanted)} wheels ({size / 2**20:.1f} MiB) in {args.dest}; {skipped} locked packages come from the image"
    )


if __name__ == "__main__":
    main()
