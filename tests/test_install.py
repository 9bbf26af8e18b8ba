"""The installed package: ``envs/`` is ``ris_jax.envs``, and a user's own ``envs`` package is left alone.

The wheel is built from a copy of the sources (``uv build``, so the checkout gets no ``build/``), installed
into a clean venv at the versions of ``uv.lock`` (from uv's cache, so it links rather than downloads), and
run in a user project that has its own ``envs/__init__.py``: the user's ``envs`` and ``ris_jax.envs`` import
side by side, a built-in environment steps, the code version is the checkout's, ``examples/custom_env.py``
trains the user's environment, and the installed commands train one (``ris-jax-sweep --import``), evaluate the
policy they saved (``ris-jax-evaluate``, the import re-done from ``config.json``) and the library loads it
(``load_policy``) and evaluates it to the same return.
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


USER_ENV = """
\"\"\"A user's environment: reach x = 3 from 0 by steps of -1 or +1, reward -1 per step (time limit 20).\"\"\"
import jax
import jax.numpy as jnp
from flax import struct

from ris_jax import envs


@struct.dataclass
class Params:
    max_steps_in_episode: int = 20


@struct.dataclass
class State:
    x: jax.Array
    time: jax.Array


class Reach(envs.Environment):
    name, default_params = "Reach", Params()

    def reset_env(self, key, params):
        return jnp.zeros(1), State(jnp.float32(0), jnp.int32(0))

    def step_env(self, key, state, action, params):
        x = state.x + 2.0 * action - 1.0
        return x[None], state.replace(x=x), -1.0, x >= 3, {}

    def observation_space(self, params):
        return envs.spaces.Box(-jnp.inf, jnp.inf, (1,))

    def action_space(self, params):
        return envs.spaces.Discrete(2)


envs.register("Reach", lambda **overrides: envs.from_constructor(Reach, **overrides))
"""

TINY_SWEEP = (
    "--algos ris-off-pac --betas 0.5 --seeds 1 --total-steps 256 --num-envs 4 --num-logs 1 --segments 1 "
    "--eval-episodes 2 --quiet"
).split()
"""One run of a few hundred steps: what is checked is the path, not the learning."""

LOAD_CHECK = """
import jax
import numpy as np
import user_env  # registers Reach, as the commands' --import did
from ris_jax import load_policies, load_policy
from ris_jax.learners.evaluation import evaluate_policy
from ris_jax.studies.analysis import mean_ci

saved = load_policies("out", "ris-off-pac")
act = load_policy("out", "ris-off-pac", beta=0.5, seed=0)
returns, _ = jax.jit(lambda k: evaluate_policy(k, saved.env, saved.env_params, act, 5))(jax.random.PRNGKey(3))
mean, half = mean_ci(np.asarray(returns, np.float64))
print(saved.config.env, f"{mean:.1f}")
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


def test_pyproject_installs_every_command_with_the_entry_point_of_its_module(monkeypatch):
    from ris_jax.commands import entry

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(scripts) == set(entry.COMMANDS)
    ran = []
    monkeypatch.setattr(entry, "run", ran.append)
    for command, module in entry.COMMANDS.items():
        target, _, function = scripts[command].partition(":")
        assert target == "ris_jax.commands.entry", command
        getattr(entry, function)()  # runs its own module
        assert ran.pop() == module, command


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

    # the installed commands on the user's own environment, beside the user's envs package
    (project / "user_env.py").write_text(USER_ENV)
    bin_dir = venv / "bin"
    _run(
        [str(bin_dir / "ris-jax-sweep"), "--import", "user_env", "--env", "Reach", *TINY_SWEEP, "--out", "out"],
        project,
        env,
    )
    evaluated = _run([str(bin_dir / "ris-jax-evaluate"), "out", "--episodes", "5", "--key", "3"], project, env)
    assert evaluated.startswith("Reach ris-off-pac (beta=0.5, seed=0): 5 episodes, return "), evaluated
    command_mean = evaluated.split(", return ")[1].split()[0]
    assert _run([python, "-c", LOAD_CHECK], project, env).split() == ["Reach", command_mean]
    missing = subprocess.run(
        [str(bin_dir / "ris-jax-sweep"), "--import", "no_such_module", "--env", "Reach"],
        cwd=project,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert missing.returncode == 2 and missing.stderr.strip().splitlines() == [
        "error: ris-jax-sweep: --import no_such_module: cannot import it: "
        "ModuleNotFoundError: No module named 'no_such_module'"
    ]
