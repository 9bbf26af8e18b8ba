"""experiments/evaluate.py: evaluation of a saved policy (mean and CI against SciPy), videos of MuJoCo envs
rendered headless, and the one-line errors where a video cannot be made."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import scipy.stats  # noqa: E402

from ris_jax.commands import evaluate  # noqa: E402  (before anything imports mujoco: it picks its headless backend)
from ris_jax.learners.config import TrainConfig  # noqa: E402
from ris_jax.learners.evaluation import evaluate_policy  # noqa: E402
from ris_jax.learners.train import make_learner  # noqa: E402
from ris_jax.run import grid as grid_lib  # noqa: E402
from ris_jax.run import policy_io  # noqa: E402
from ris_jax.studies.sweep import SweepSpec, run_sweep  # noqa: E402

MUJOCO_ENV = "brax:inverted_pendulum"  # the smallest MuJoCo model: cheap to compile and to render


@pytest.fixture(scope="module")
def cartpole(tmp_path_factory):
    out = tmp_path_factory.mktemp("cartpole")
    config = TrainConfig(env="CartPole-v1", total_steps=800, num_envs=4, num_logs=2, eval_episodes=2)
    run_sweep(SweepSpec(config, ("ris-off-pac",), (0.0, 1.0), 2), out)
    return out


@pytest.fixture(scope="module")
def mujoco_policies(tmp_path_factory):
    """Saved (initial, untrained) policies of a MuJoCo environment, written the way a sweep writes them."""
    out = tmp_path_factory.mktemp("mujoco")
    config = TrainConfig(algo="ris-off-pac", env=MUJOCO_ENV, total_steps=64, num_envs=1, num_logs=1)
    grid = grid_lib.Grid(config, {"beta": (0.5,)}, 1)
    learner = make_learner(config)
    states = jax.vmap(learner.init)(grid.keys(), grid.hyper())
    policy_io.save_policies(out, "ris-off-pac", grid, "initial policies", jax.vmap(learner.policy)(states))
    return out


def test_evaluation_prints_the_mean_and_the_t_interval(cartpole, capsys):
    assert evaluate.main([str(cartpole), "--beta", "1", "--seed", "1", "--episodes", "8", "--key", "3"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    saved = policy_io.load_policies(cartpole, "ris-off-pac")
    act = policy_io.load_policy(cartpole, "ris-off-pac", 1.0, 1)
    returns, _ = evaluate_policy(jax.random.PRNGKey(3), saved.env, saved.env_params, act, 8)
    returns = np.asarray(returns, np.float64)
    mean = returns.mean()
    low, high = scipy.stats.t.interval(0.95, len(returns) - 1, loc=mean, scale=scipy.stats.sem(returns))
    if not np.isfinite(low):  # all returns equal: SciPy gives NaN, the interval is the point itself
        low = high = mean
    expected = f"return {mean:.1f} (95% CI {low:.1f} to {high:.1f})"
    assert line.startswith("CartPole-v1 ris-off-pac (beta=1, seed=1): 8 episodes, ") and expected in line, line


def test_bad_runs_and_non_mujoco_videos_are_one_line_errors(cartpole, capsys, tmp_path):
    with pytest.raises(SystemExit) as stop:
        evaluate.main([str(cartpole), "--beta", "0.5"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no saved run has" in err and "0.5" in err
    with pytest.raises(SystemExit) as stop:
        evaluate.main([str(cartpole), "--beta", "0", "--video", str(tmp_path / "v.mp4")])
    err = capsys.readouterr().err.strip()
    assert stop.value.code == 2 and len(err.splitlines()) == 1
    assert "CartPole-v1 is not a MuJoCo environment" in err


@pytest.mark.slow
def test_video_of_a_mujoco_policy(mujoco_policies, tmp_path, capsys):
    import imageio.v3 as iio

    if os.environ["MUJOCO_GL"] not in ("egl", "osmesa"):
        pytest.skip(f"MUJOCO_GL={os.environ['MUJOCO_GL']} is no headless backend")
    video = tmp_path / "rollout.mp4"
    argv = [str(mujoco_policies), "--video", str(video), "--video-steps", "12", "--episodes", "2"]
    argv += ["--width", "96", "--height", "64"]
    try:
        assert evaluate.main(argv) == 0
    except SystemExit:
        err = capsys.readouterr().err
        pytest.skip(f"no headless OpenGL on this machine: {err.strip()}")  # the error path is tested below
    out = capsys.readouterr().out
    frames = iio.imread(video)
    saved = policy_io.load_policies(mujoco_policies, "ris-off-pac")
    assert saved.record["env"] == MUJOCO_ENV
    # One frame after the reset and one per step of the episode (at most the 12 steps asked for).
    assert 2 <= frames.shape[0] <= 13 and frames.shape[1:] == (64, 96, 3)
    assert f"{frames.shape[0]} frames" in out
    assert np.ptp(frames[0].astype(np.int16)) > 0  # not a blank image


@pytest.mark.slow
def test_no_opengl_backend_is_a_one_line_error(mujoco_policies, tmp_path):
    """MUJOCO_GL=osmesa where OSMesa is not installed (as on the project's CPU machine): one line, status 2."""
    probe = "import ctypes.util, sys; sys.exit(0 if ctypes.util.find_library('OSMesa') else 1)"
    if subprocess.run([sys.executable, "-c", probe]).returncode == 0:
        pytest.skip("OSMesa is installed here, so MUJOCO_GL=osmesa renders")
    env = {**os.environ, "MUJOCO_GL": "osmesa"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "evaluate.py"), str(mujoco_policies)]
        + ["--video", str(tmp_path / "v.mp4"), "--episodes", "1"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    lines = [line for line in proc.stderr.splitlines() if line.strip() and "Warning" not in line and "warn" not in line]
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("error: evaluate.py: --video: "), proc.stderr[-2000:]
    assert not (tmp_path / "v.mp4").exists()
