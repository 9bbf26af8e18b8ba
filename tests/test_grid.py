"""The one grid runner with every kind of learner: a baseline checkpoints and resumes mid-run bit for bit,
the grid's runs equal ``train`` alone, traced axes other than beta work, and bad grids are refused."""

from __future__ import annotations

import logging

import jax
import numpy as np
import pytest

from ris_jax.learners.baselines import PPOConfig, ppo
from ris_jax.learners.config import ConfigError, TrainConfig
from ris_jax.run import grid as grid_lib

PPO = PPOConfig(
    env="CartPole-v1", num_envs=2, rollout_length=16, total_steps=128, num_logs=4, eval_episodes=1, hidden_sizes=(8,)
)
RIS = TrainConfig(total_steps=256, num_envs=4, num_logs=4, eval_episodes=1, hidden_sizes=(8,))


def _run_stopped_after(grid, out, name, chunks):
    """``run_grid`` asked to stop once ``chunks`` chunks are done (each is a segment end here: saved there)."""
    done = [0]

    def on_chunk(progress):
        done[0] = progress.done

    with pytest.raises(grid_lib.Stopped, match=f"{name}: stopped after chunk {chunks} of"):
        grid_lib.run_grid(grid, out, name, on_chunk=on_chunk, should_stop=lambda: done[0] >= chunks)


def _same(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=np.asarray(a[k]).dtype.kind == "f"), k


@pytest.fixture(scope="module")
def ppo_reference():
    return grid_lib.run_segments(grid_lib.Grid(PPO, {}, (0, 3), segments=4))


def test_a_baseline_resumes_mid_run_bit_for_bit(ppo_reference, tmp_path, caplog):
    grid = grid_lib.Grid(PPO, {}, (0, 3), segments=4)
    _run_stopped_after(grid, tmp_path, "ppo", 2)
    assert (tmp_path / "progress_ppo.npz").exists() and not (tmp_path / "runs_ppo.npz").exists()
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        resumed = grid_lib.run_grid(grid, tmp_path, "ppo")
    assert "ppo: resuming after chunk 2 of 4" in caplog.text
    _same(resumed, ppo_reference)
    assert not (tmp_path / "checkpoint_ppo").exists()


def test_a_baseline_grid_equals_train_alone(ppo_reference):
    train = jax.jit(ppo.make_train(PPO))
    _, alone = train(jax.random.PRNGKey(3))
    for name, value in alone.items():  # vmapped against alone: equal up to float rounding
        np.testing.assert_allclose(ppo_reference[name][1], np.asarray(value), rtol=1e-4, atol=1e-6, err_msg=name)


def test_a_damaged_baseline_checkpoint_gives_one_message_and_a_recompute(ppo_reference, tmp_path, caplog):
    grid = grid_lib.Grid(PPO, {}, (0, 3), segments=4)
    _run_stopped_after(grid, tmp_path, "ppo", 1)
    progress = tmp_path / "progress_ppo.npz"
    progress.write_bytes(progress.read_bytes()[:50])
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        again = grid_lib.run_grid(grid, tmp_path, "ppo")
    (line,) = [r.getMessage() for r in caplog.records]
    assert line.startswith("ignoring progress_ppo.npz: it is unreadable (") and line.endswith(
        "; recomputing ppo from the start"
    )
    _same(again, ppo_reference)


def test_any_traced_field_is_an_axis():
    grid = grid_lib.Grid(RIS, {"gap": (0.0, 0.5), "actor_lr": (1e-3, 3e-3)}, 2)
    assert grid.num_runs == 8
    np.testing.assert_array_equal(grid.run_values("gap"), np.repeat(np.float32([0.0, 0.0, 0.5, 0.5]), 2))
    np.testing.assert_array_equal(grid.run_values("actor_lr"), np.repeat(np.float32([1e-3, 3e-3, 1e-3, 3e-3]), 2))
    hyper = grid.hyper()
    np.testing.assert_array_equal(hyper.gap, grid.run_values("gap"))
    np.testing.assert_array_equal(hyper.beta, np.full(8, RIS.beta, np.float32))


@pytest.mark.parametrize(
    "axes, seeds, message",
    [
        ({"depth": (1.0,)}, 2, "'depth' is not a traced field"),
        ({"gap": (0.2, 1.5)}, 2, r"gaps\[1\]=1.5 is not allowed; it must lie in \[0, 1\]"),
        ({"actor_lr": (0.0,)}, 2, r"actor_lrs\[0\]=0.0 is not allowed; it must be a positive finite number"),
        ({"beta": (0.5, 0.5)}, 2, "0.5 appears more than once"),
        ({"beta": ()}, 2, "give a non-empty tuple"),
        ({}, 0, "seeds=0 is not allowed"),
        ({}, (1, 1), "give distinct non-negative integers"),
        ({"step_scale": (1.0, -2.0)}, 2, r"step_scales\[1\]=-2.0 is not allowed; it must be a positive finite"),
        ({"step_scale": (1.0,), "critic_lr": (1e-3,)}, 2, "'step_scale' multiplies critic_lr; give one of the two"),
    ],
)
def test_bad_grids_are_refused_before_anything_compiles(axes, seeds, message):
    with pytest.raises(ConfigError, match=message):
        grid_lib.Grid(RIS, axes, seeds)


def test_a_baseline_has_no_traced_axes_but_the_step_scale():
    with pytest.raises(ConfigError, match="'beta' is not a traced field; choose from \\['step_scale'\\]"):
        grid_lib.Grid(PPO, {"beta": (0.5,)}, 2)
    hyper = grid_lib.Grid(PPO, {"step_scale": (0.5, 2.0)}, 2).hyper()
    np.testing.assert_array_equal(hyper.step_scale, np.float32([0.5, 0.5, 2.0, 2.0]))


def test_the_step_scale_axis_multiplies_both_ris_step_sizes():
    hyper = grid_lib.Grid(RIS, {"beta": (0.0, 1.0), "step_scale": (0.3, 3.0)}, 1).hyper()
    scales = np.array([0.3, 3.0, 0.3, 3.0])  # the last axis fastest
    np.testing.assert_allclose(np.asarray(hyper.actor_lr, np.float64), scales * RIS.actor_lr, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(hyper.critic_lr, np.float64), scales * RIS.critic_lr, rtol=1e-7)
    np.testing.assert_array_equal(hyper.beta, np.float32([0.0, 0.0, 1.0, 1.0]))


@pytest.mark.parametrize("segments", [3, 0, True])
def test_segments_must_divide_the_logging_chunks_or_be_none(segments):
    with pytest.raises(ConfigError, match=f"segments={segments!r} is not allowed; it must divide num_logs=4"):
        grid_lib.Grid(RIS, {}, 2, segments=segments)
    assert grid_lib.Grid(RIS, {}, 2, segments=None).segments is None
