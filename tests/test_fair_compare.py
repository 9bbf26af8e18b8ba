"""The comparison's fairness machinery: the traced step-size multiplier against NumPy optimizers, the tuning
grid's scores and pick against a NumPy recomputation from the saved arrays, runs without a time limit, and
bad tuning input.

One end-to-end tuning run of the script compiles 4 tiny programs (RIS-off-PAC and A2C, tuning and reported).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import logging
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ris_jax.core.errors import ConfigError
from ris_jax.learners import loop
from ris_jax.run import grid
from ris_jax.studies import compare

ROOT = Path(__file__).resolve().parents[1]


def _load_script():
    """The command of ``experiments/compare.py``: ``ris_jax.commands.compare``."""
    return importlib.import_module("ris_jax.commands.compare")


# --------------------------------------------------------------------------- the step-size multiplier


def _numpy_adam(grads: list[np.ndarray], lr: float, eps: float = 1e-8) -> list[np.ndarray]:
    """Adam's updates (Kingma & Ba 2015, Algorithm 1) in float64."""
    m = v = np.zeros_like(grads[0])
    out = []
    for t, g in enumerate(grads, 1):
        m = 0.9 * m + 0.1 * g
        v = 0.999 * v + 0.001 * g**2
        out.append(-lr * (m / (1 - 0.9**t)) / (np.sqrt(v / (1 - 0.999**t)) + eps))
    return out


def _numpy_rmsprop(grads: list[np.ndarray], lr: float, decay: float = 0.99, eps: float = 1e-5) -> list[np.ndarray]:
    """RMSprop with eps outside the square root (optax's ``eps_in_sqrt=False``), float64."""
    v = np.zeros_like(grads[0])
    out = []
    for g in grads:
        v = decay * v + (1 - decay) * g**2
        out.append(-lr * g / (np.sqrt(v) + eps))
    return out


@pytest.mark.parametrize(
    "name, make, reference",
    [
        ("adam", lambda lr: optax.adam(lr), _numpy_adam),
        ("rmsprop", lambda lr: optax.rmsprop(lr, decay=0.99, eps=1e-5, eps_in_sqrt=False), _numpy_rmsprop),
    ],
)
@pytest.mark.parametrize("scale", [0.3, 1.0, 3.0])
def test_step_scale_is_the_step_size_times_the_multiplier(name, make, reference, scale):
    rng = np.random.default_rng(0)
    grads = [rng.normal(size=5) for _ in range(4)]
    lr = 1e-3
    optimizer = loop.step_scaled(make(lr))
    state = loop.with_step_scale(optimizer.init(jnp.zeros(5)), scale)
    got = []
    for g in grads:
        update, state = optimizer.update(jnp.asarray(g, jnp.float32), state)
        got.append(np.asarray(update, np.float64))
    np.testing.assert_allclose(np.stack(got), np.stack(reference(grads, lr * scale)), rtol=2e-5, atol=1e-9)


def test_multiplier_one_leaves_the_updates_unchanged_bit_for_bit():
    grads = jnp.asarray(np.random.default_rng(1).normal(size=(3, 7)), jnp.float32)
    plain, scaled = optax.adam(2.5e-4), loop.step_scaled(optax.adam(2.5e-4))
    p_state, s_state = plain.init(grads[0]), scaled.init(grads[0])
    for g in grads:
        p_update, p_state = jax.jit(plain.update)(g, p_state)
        s_update, s_state = jax.jit(scaled.update)(g, s_state)
        assert np.array_equal(np.asarray(p_update), np.asarray(s_update))


def test_with_step_scale_needs_a_step_scaled_optimizer():
    with pytest.raises(ConfigError, match="step-scaled"):
        loop.with_step_scale(optax.adam(1e-3).init(jnp.zeros(2)), 2.0)


# --------------------------------------------------------------------------- planning


def _spec(**changes):
    """A small spec: 20 episodes on each of its tasks (CartPole-v0 and MountainCar-v0 unless given)."""
    tasks = changes.pop("tasks", ("CartPole-v0", "MountainCar-v0"))
    values = dict(
        tasks=tasks,
        algos=("ris-off-pac", "ris-off-pac-64x64", "ppo", "pg"),
        episodes=tuple((task, 20) for task in tasks),
        seeds=(0, 1),
        num_logs=2,
        check_power=False,
    )
    return compare.ComparisonSpec(**{**values, **changes})


def test_without_a_time_limit_the_cap_is_episodes_times_1000_and_no_training_episode_reaches_it():
    spec = _spec(time_limit=False)
    runs = {(r.task, r.algo): r for r in compare.plan_runs(spec)}
    assert set(runs) == {(t, a) for t in spec.tasks for a in ("ris-off-pac", "ris-off-pac-64x64", "ppo")}
    assert spec.skipped() == [
        (t, "pg", "PG (REINFORCE) needs a time limit (whole episodes inside one fixed-length rollout)")
        for t in spec.tasks
    ]
    for run in runs.values():
        assert not run.time_limited and run.time_limit == 200
        assert run.step_budget == 20 * 1000 == run.config.total_steps
        assert run.config.env_overrides == (("max_steps_in_episode", run.step_budget),)
        # Each parallel environment takes total_steps / num_envs steps: fewer than the raised limit.
        assert run.config.total_steps // run.config.num_envs < run.step_budget


def test_matched_capacity_row_has_the_baselines_networks():
    runs = {r.algo: r for r in compare.plan_runs(_spec(tasks=("CartPole-v0",)))}
    matched, ppo, ris = runs["ris-off-pac-64x64"], runs["ppo"], runs["ris-off-pac"]
    assert (matched.config.hidden_sizes, matched.config.activation) == (ppo.config.hidden_sizes, "tanh")
    assert (ris.config.hidden_sizes, ris.config.activation) == ((24,), "relu")
    assert "ris-off-pac-64x64" in compare.TESTED_ALGOS and "ppo" not in compare.TESTED_ALGOS


@pytest.mark.parametrize(
    "changes, words",
    [
        (lambda: dict(tune=True, tuning=compare.Tuning(seeds=(1, 7))), "also reported seeds"),
        (lambda: dict(tune=True, tuning=compare.Tuning(step_scales=(1.0, 0.0))), "positive"),
        (lambda: dict(tune=True, tuning=compare.Tuning(step_scales=(1.0, 1.0))), "each multiplier once"),
        (lambda: dict(tuning=compare.Tuning(joint=True)), "cannot apply: tune is off"),
        (lambda: dict(tasks=("Pendulum-v1",), episodes=(("Pendulum-v1", 5),), time_limit=False), "no terminal state"),
        (lambda: dict(segments=0), "segments=0 is not allowed; give a positive number"),
        (lambda: dict(segments=True), "segments=True is not allowed"),
        (lambda: dict(segments=3), "segments=3 is not allowed for ris-off-pac on CartPole-v0: it must divide its 2"),
    ],
)
def test_bad_tuning_or_time_limit_raises_before_compiling(changes, words):
    with pytest.raises(ConfigError, match=words):
        compare.plan_runs(_spec(**changes()))


def test_settings_caption_says_what_the_rows_hold():
    """SAC runs beside other learners (Pendulum-v1, Humanoid): the caption names its evaluation protocol only where it
    has a row, and claims nothing about where it runs."""

    def row(task, algo):
        return {c: "" for c in compare.SETTINGS_COLUMNS} | {"task": task, "algo": algo, "normalize_observations": True}

    with_sac = compare.settings_markdown([row("Pendulum-v1", "sac"), row("Pendulum-v1", "ris-off-pac")])
    assert "except SAC, which acts with its deterministic mean action" in with_sac
    assert "no other learner" not in with_sac and "only on Pendulum" not in with_sac
    assert "SAC" not in compare.settings_markdown([row("Humanoid", "ppo"), row("Humanoid", "a3c")]).split("\n\n")[0]


def test_ris_hyperparameters_scale_the_actor_and_critic_steps_only():
    run = next(r for r in compare.plan_runs(_spec(tasks=("CartPole-v0",))) if r.algo == "ris-off-pac")
    program = compare.program_grid(run, (100, 101), (0.3, 3.0))  # runs: multiplier slowest
    hyper = program.hyper()
    scales = np.array([0.3, 0.3, 3.0, 3.0])
    np.testing.assert_allclose(np.asarray(hyper.actor_lr, np.float64), scales * run.config.actor_lr, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(hyper.critic_lr, np.float64), scales * run.config.critic_lr, rtol=1e-7)
    np.testing.assert_array_equal(np.asarray(hyper.beta), np.float32([0.5] * 4))
    np.testing.assert_array_equal(np.asarray(hyper.gap), np.float32([run.config.gap] * 4))
    np.testing.assert_array_equal(program.run_seeds(), [100, 101, 100, 101])
    ppo = next(r for r in compare.plan_runs(_spec(tasks=("CartPole-v0",))) if r.algo == "ppo")
    np.testing.assert_array_equal(compare.program_grid(ppo, (0, 1), (0.3, 3.0)).hyper().step_scale, np.float32(scales))
    assert compare.program_grid(ppo, (0, 1)).hyper() is None  # no multiplier: the step sizes as configured


# --------------------------------------------------------------------------- end to end, tuned

TUNED_ARGS = ["--tasks", "CartPole-v0", "--algos", "ris-off-pac", "a3c", "--episodes", "CartPole-v0=8"]
TUNED_ARGS += ["--seeds", "0", "1", "--num-logs", "4", "--eval-episodes", "2", "--bootstrap-reps", "50", "--quiet"]
TUNED_ARGS += ["--no-check-power"]  # 2 seeds: a smoke run
# The multiplier's machinery alone (the last 8: the tuning's).
TUNED_ARGS += ["--tune", "--tune-step-scales", "0.5", "2", "--tune-seeds", "100", "101", "--no-tune-second-axis"]


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    out = tmp_path_factory.mktemp("tuned")
    assert _load_script().main([*TUNED_ARGS, "--out", str(out)]) == 0
    return out


def test_tuning_picks_the_best_multiplier_recomputed_from_the_saved_arrays(tuned):
    config = json.loads((tuned / "config.json").read_text())
    assert config["tuning"]["seeds"] == [100, 101] and config["seeds"] == [0, 1]
    picked = {r["algo"]: r["step_scale"] for r in config["runs"]}
    for algo in ("ris-off-pac", "a3c"):
        with np.load(tuned / f"runs_tune_CartPole-v0_{algo}.npz") as data:
            assert list(data["step_scale"]) == [0.5, 0.5, 2.0, 2.0] and list(data["seed"]) == [100, 101, 100, 101]
            evals = data["eval_return"].astype(np.float64)  # [4 runs, 4 chunks]: the last quarter is the last chunk
            finite = np.all(data["nonfinite"] == 0, axis=1)
        per_setting = np.where(finite, evals[:, -1], -np.inf).reshape(2, 2).mean(axis=1)
        assert picked[algo] == [0.5, 2.0][int(np.argmax(per_setting))]
        with np.load(tuned / f"runs_CartPole-v0_{algo}.npz") as data:
            assert list(data["seed"]) == [0, 1] and list(data["step_scale"]) == [picked[algo]] * 2
    settings = (tuned / "settings.csv").read_text()
    assert "stochastic" in settings and (tuned / "tuning.md").is_file()
    assert "**Tuning.**" in (tuned / "report.md").read_text()


def test_tuned_reported_run_equals_a_run_with_the_step_sizes_set_directly(tuned):
    """The multiplier is the step size: A2C at multiplier s equals A2C with learning_rate s x default."""
    config = json.loads((tuned / "config.json").read_text())
    entry = next(r for r in config["runs"] if r["algo"] == "a3c")
    scale = entry["step_scale"]
    with np.load(tuned / "runs_CartPole-v0_a3c.npz") as data:
        tuned_returns = data["eval_return"]
    script = _load_script()
    spec = script.build_spec(
        script.parse_args([*TUNED_ARGS[:-8], "--a3c-learning-rate", repr(entry["config"]["learning_rate"] * scale)])
    )
    (direct,) = [r for r in compare.plan_runs(spec) if r.algo == "a3c"]
    metrics, _ = compare.run_entry(direct, spec.seeds)
    np.testing.assert_allclose(metrics["eval_return"], tuned_returns, rtol=1e-5)


# --------------------------------------------------------------------------- segments: stop and resume


def test_a_comparison_program_in_segments_resumes_after_a_stop_bit_for_bit(tmp_path, caplog):
    """--segments 2: a tuning program stopped after its first segment resumes from that save and ends with the
    arrays of an uninterrupted run, bit for bit; the saved result is not taken for the one-call program's."""
    (run,) = compare.plan_runs(_spec(tasks=("CartPole-v0",), algos=("ris-off-pac",), segments=2))
    assert run.segments == 2 and run.config.num_logs == 2
    seeds, scales = (100, 101), (0.5, 2.0)
    whole, stopped = tmp_path / "uninterrupted", tmp_path / "stopped"
    whole.mkdir(), stopped.mkdir()
    reference, _, _ = compare.run_or_load(whole, "tune_x", run, seeds, scales)
    path = stopped / "runs_tune_x.npz"
    # Asked while compiling too (a stop there keeps nothing): the stop comes once the first segment is saved.
    first_saved = lambda: (stopped / "progress_tune_x.npz").exists()  # noqa: E731
    with pytest.raises(grid.Stopped, match="tune_x: stopped after chunk 1 of 2"):
        compare.run_or_load(stopped, "tune_x", run, seeds, scales, should_stop=first_saved)
    assert (stopped / "progress_tune_x.npz").exists() and not path.exists()
    with caplog.at_level(logging.INFO, logger="ris_jax"):
        resumed, _, reused = compare.run_or_load(stopped, "tune_x", run, seeds, scales)
    assert "tune_x: resuming after chunk 1 of 2" in caplog.text and not reused
    assert compare.same_arrays(resumed, reference)
    assert not (stopped / "progress_tune_x.npz").exists() and not (stopped / "checkpoint_tune_x").exists()
    assert compare.same_arrays(compare.run_or_load(stopped, "tune_x", run, seeds, scales)[0], reference)
    one_call = compare.program_grid(dataclasses.replace(run, segments=None), seeds, scales)
    assert grid.finished_result(one_call, stopped, "tune_x") is None  # a segmented result is not the one-call one


JOINT_ARGS = [*TUNED_ARGS[:3], "a3c", *TUNED_ARGS[5:], "--tune-joint"]  # one learner: one compile


@pytest.fixture(scope="module")
def joint(tmp_path_factory):
    out = tmp_path_factory.mktemp("joint")
    assert _load_script().main([*JOINT_ARGS, "--out", str(out)]) == 0
    return out


def test_joint_tuning_reports_its_own_runs_at_the_multiplier_picked_on_the_tuning_seeds(joint):
    """--tune-joint: one program runs every multiplier on tuning + reported seeds; the pick sees the tuning seeds only,
    and the reported results (as the stored folder is read back) are that program's rows."""
    config = json.loads((joint / "config.json").read_text())
    (entry,) = config["runs"]
    reported = compare.load_comparison(joint).results["CartPole-v0"]["a3c"]
    with np.load(joint / "runs_tune_CartPole-v0_a3c.npz") as tune:
        assert list(tune["seed"]) == [100, 101, 0, 1] * 2 and list(tune["step_scale"]) == [0.5] * 4 + [2.0] * 4
        evals = tune["eval_return"].astype(np.float64).reshape(2, 4, -1)
        finite = np.all(tune["nonfinite"] == 0, axis=1).reshape(2, 4)
        on_tuning_seeds = np.where(finite[:, :2], evals[:, :2, -1], -np.inf).mean(axis=1)
        row = int(np.argmax(on_tuning_seeds))
        assert entry["step_scale"] == reported.run.step_scale == [0.5, 2.0][row]
        np.testing.assert_array_equal(reported.metrics["eval_return"], tune["eval_return"][4 * row + 2 : 4 * row + 4])
    assert not (joint / "runs_CartPole-v0_a3c.npz").exists()  # the reported seeds' runs are the program's rows
    assert any("joint" in note for note in entry["notes"])
    assert "reported seeds ran in the same program" in (joint / "tuning.md").read_text()
    # A second call reuses the one program, with the same tables.
    table1 = (joint / "table1.md").read_text()
    assert _load_script().main([*JOINT_ARGS, "--out", str(joint)]) == 0
    assert json.loads((joint / "config.json").read_text())["programs_reused"] == 1
    assert (joint / "table1.md").read_text() == table1
