"""Policies of every learner (issue 27, item 7): the greedy action mode, and the baselines' final policies saved
and loaded through ``ris_jax.run.policy_io`` as the RIS learners' are.

The greedy actions are checked against the policy networks computed by hand in NumPy (float64): the argmax
of the logits, the Gaussian's mean clipped to the action box, SAC's squashed mean. A baseline's grid run
as one call (the comparison's path) saves its policies; reloaded, they equal the run program's final
policies, and act to the return of each run's last in-run evaluation (SAC's also to the
runs trained again here, and to ``Learner.evaluate`` of their states). ``ris-jax-evaluate --deterministic``
reports the greedy policy's return.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ris_jax.commands import evaluate
from ris_jax.envs import prng
from ris_jax.learners import loop, registry
from ris_jax.learners.baselines import PGConfig, PPOConfig, SACConfig
from ris_jax.learners.config import TrainConfig
from ris_jax.learners.evaluation import evaluate_policy
from ris_jax.run import grid as grid_lib
from ris_jax.run import policy_io

ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}

GREEDY = {
    "ris-discrete": TrainConfig(env="CartPole-v1", total_steps=800, num_envs=8, num_logs=2),
    "ris-gaussian": TrainConfig(env="Pendulum-v1", total_steps=800, num_envs=8, num_logs=2),
    "ppo": PPOConfig(env="CartPole-v0", total_steps=2048, num_logs=2),
    "pg-gaussian": PGConfig(env="Pendulum-v1", total_steps=8000, num_logs=2),
    "sac": SACConfig(env="Pendulum-v1", total_steps=400, learning_starts=300, num_logs=2),
}


def _heads_by_hand(actor: dict, obs: np.ndarray, activation: str) -> list[np.ndarray]:
    """The outputs of the policy network's heads (``Dense_0`` the logits or mean, SAC's ``Dense_1`` its log-std
    pre-activation) for ``obs``, in float64: the hidden layers of ``MLP_0`` in order, then each head."""
    params = jax.tree.map(lambda leaf: np.asarray(leaf, np.float64), actor["params"])
    h = obs.astype(np.float64)
    for i in range(len(params["MLP_0"])):
        layer = params["MLP_0"][f"Dense_{i}"]
        h = ACTIVATIONS[activation](h @ layer["kernel"] + layer["bias"])
    heads = sorted(name for name in params if name.startswith("Dense_"))
    return [h @ params[name]["kernel"] + params[name]["bias"] for name in heads]


@pytest.mark.parametrize("case", list(GREEDY))
def test_the_greedy_action_is_the_networks_mode_computed_by_hand(case):
    config = GREEDY[case]
    learner = registry.make_learner(config)
    state = learner.init(jax.random.PRNGKey(7), registry.hyper(config))
    policy = learner.policy(state)
    # parameters moved off their initialisation, so that the greedy actions differ between observations
    leaves, tree = jax.tree.flatten(policy["actor"])
    noise = np.random.default_rng(1)
    policy["actor"] = jax.tree.unflatten(
        tree, [leaf + 0.3 * noise.normal(size=leaf.shape).astype(np.float32) for leaf in leaves]
    )
    space = config.environment
    observations = np.random.default_rng(0).normal(size=(32, space.obs_dim)).astype(np.float32)
    act = jax.jit(jax.vmap(learner.act, in_axes=(None, 0, 0, None)), static_argnums=3)
    keys = jax.random.split(jax.random.PRNGKey(1), 32)
    greedy = np.asarray(act(policy, keys, observations, True))
    again = np.asarray(act(policy, jax.random.split(jax.random.PRNGKey(2), 32), observations, True))
    sampled = np.asarray(act(policy, keys, observations, False))
    head = _heads_by_hand(policy["actor"], observations, config.activation)[0]  # obs_stats start at 0 and 1
    if space.discrete:
        expected = np.argmax(head, axis=-1)
        assert greedy.dtype == np.int32 and np.array_equal(greedy, expected) and len(set(expected)) > 1
    elif case == "sac":
        centre, scale = (space.action_high + space.action_low) / 2, (space.action_high - space.action_low) / 2
        expected = centre + scale * np.tanh(head)
        np.testing.assert_allclose(greedy, expected, rtol=1e-5, atol=1e-5)
    else:
        expected = np.clip(head, space.action_low, space.action_high)
        np.testing.assert_allclose(greedy, expected, rtol=1e-5, atol=1e-5)
        inside = np.abs(head) < space.action_high
        assert inside.any() and not inside.all()  # both the mean itself and the clip to the box are checked
    assert np.array_equal(greedy, again)  # the key does not matter
    assert not np.array_equal(sampled, greedy)  # while sampling does depend on it


BASELINES = {
    "ppo": PPOConfig(
        env="CartPole-v0",
        total_steps=1024,
        num_logs=2,
        eval_episodes=3,
        normalize_observations=True,
        hidden_sizes=(32,),
    ),
    "sac": SACConfig(
        env="Pendulum-v1", total_steps=400, learning_starts=300, num_logs=2, eval_episodes=3, hidden_sizes=(32, 32)
    ),
}
"""A3C's policies are checked where the comparison saves them (tests/test_compare.py, ``e2e``); PG acts through
the same functions as A3C and PPO (``common.actor_policy``, ``common.actor_critic_act``; its greedy action above)."""


@pytest.fixture(scope="module")
def baseline_folder(tmp_path_factory):
    """PPO's grid (2 step-size multipliers x 2 seeds) and SAC's (2 seeds) run as one call,
    as the comparison runs its programs, with an output folder; ``{name: (grid, metrics)}``."""
    out = tmp_path_factory.mktemp("baseline_policies")
    runs = {}
    for name, config in BASELINES.items():
        axes = {grid_lib.STEP_SCALE: (1.0, 2.0)} if name == "ppo" else {}
        grid = grid_lib.Grid(config, axes, 2, segments=None)
        runs[name] = grid, grid_lib.run_segments(grid, out, name)
    return out, runs


def last_evaluation_matches(saved: policy_io.SavedPolicies, grid: grid_lib.Grid, metrics: dict) -> None:
    """The reloaded policies, evaluated with the key of each run's last in-run evaluation (``loop.chunked``: the
    second half of the last chunk key), give that evaluation's mean return (``eval_return``). Equal up to
    float32 rounding: XLA sums the returns inside the fused run program in its own order."""
    learner = registry.make_learner(grid.config)
    hyper, hyper_axis = (grid.hyper(), 0) if grid.axes else (registry.hyper(grid.config), None)
    chunk_keys = jax.vmap(learner.init, in_axes=(0, hyper_axis))(grid.keys(), hyper).chunk_keys
    eval_keys = jax.vmap(lambda keys: prng.split(keys[-1])[1])(chunk_keys)
    greedy = isinstance(grid.config, SACConfig)  # SAC's own evaluation is greedy

    def evaluation(policy, key):
        act = lambda k, obs: saved.act(policy, k, obs, greedy)  # noqa: E731  (what act_fn(run) returns)
        return jnp.mean(evaluate_policy(key, saved.env, saved.env_params, act, grid.config.eval_episodes)[0])

    got = jax.jit(jax.vmap(evaluation))(saved.params, eval_keys)
    np.testing.assert_allclose(np.asarray(got), metrics["eval_return"][:, -1], rtol=1e-5)


@pytest.mark.parametrize("name", list(BASELINES))
def test_a_baselines_saved_policy_is_its_final_one_and_acts_as_its_last_evaluation(baseline_folder, name):
    out, runs = baseline_folder
    grid, metrics = runs[name]
    saved = policy_io.load_policies(out, name)
    assert saved.config == grid.config and type(saved.config) is type(grid.config)
    assert saved.record["config_class"] == type(grid.config).__name__
    # The program's own final policies, from the run program again (cached: the same program, nothing compiled).
    inputs = (grid.keys(), grid.hyper()) if grid.axes else (grid.keys(),)
    _, expected = grid_lib._whole_run_executable(grid.config, grid.num_runs, bool(grid.axes), True)(*inputs)
    assert jax.tree.structure(saved.params) == jax.tree.structure(expected)
    for got, want in zip(jax.tree.leaves(saved.params), jax.tree.leaves(expected)):
        assert got.dtype == want.dtype and np.array_equal(np.asarray(got), np.asarray(want))
    last_evaluation_matches(saved, grid, metrics)


def test_sacs_saved_policy_equals_the_runs_trained_again_and_acts_as_their_evaluation(baseline_folder):
    """Independently of the run program: the same runs trained by ``jit(vmap(train))`` here end with the saved
    parameters, and the reloaded policies act to the returns of ``Learner.evaluate`` with the same key."""
    out, runs = baseline_folder
    grid, _ = runs["sac"]
    learner = registry.make_learner(grid.config)
    states, _ = jax.jit(jax.vmap(loop.train_of(learner), in_axes=(0, None)))(grid.keys(), None)
    saved = policy_io.load_policies(out, "sac")
    for got, want in zip(jax.tree.leaves(saved.params), jax.tree.leaves(jax.vmap(learner.policy)(states))):
        assert np.array_equal(np.asarray(got), np.asarray(want))
    key = jax.random.PRNGKey(11)
    in_run, _ = jax.jit(jax.vmap(learner.evaluate, in_axes=(0, None)))(states, key)
    for run in range(grid.num_runs):
        act = saved.act_fn(run, deterministic=True)
        reloaded, _ = evaluate_policy(key, saved.env, saved.env_params, act, grid.config.eval_episodes)
        np.testing.assert_array_equal(np.asarray(reloaded), np.asarray(in_run[run]))


def test_load_policy_selects_a_baseline_run_by_seed_and_step_scale(baseline_folder):
    out, _ = baseline_folder
    saved = policy_io.load_policies(out, "ppo")
    np.testing.assert_array_equal(saved.runs["step_scale"], np.float32([1, 1, 2, 2]))
    np.testing.assert_array_equal(saved.runs["seed"], [0, 1, 0, 1])
    obs = jnp.asarray([0.01, -0.02, 0.03, 0.04], jnp.float32)
    key = jax.random.PRNGKey(0)
    for run, (scale, seed) in enumerate([(1.0, 0), (1.0, 1), (2.0, 0), (2.0, 1)]):
        act = policy_io.load_policy(out, "ppo", seed=seed, step_scale=scale, deterministic=True)
        policy = jax.tree.map(lambda leaf, run=run: leaf[run], saved.params)
        assert int(act(key, obs)) == int(saved.act(policy, key, obs, True))
    with pytest.raises(ValueError, match=r"step_scale is not given; the saved runs have step_scale in \[1\.0, 2\.0\]"):
        policy_io.load_policy(out, "ppo", seed=0)


def test_evaluate_deterministic_reports_the_greedy_policys_return(baseline_folder, capsys):
    out, _ = baseline_folder
    argv = [str(out), "--algo", "ppo", "--seed", "1", "--episodes", "4", "--deterministic"]
    for bad, message in [
        ([*argv, "--beta", "0"], "beta=0.0: the saved runs have no axis 'beta'"),  # a grid without a beta
        (argv, "step_scale is not given; the saved runs have step_scale in [1.0, 2.0]"),  # two step sizes
    ]:
        with pytest.raises(SystemExit) as stop:
            evaluate.main(bad)
        lines = capsys.readouterr().err.strip().splitlines()
        assert stop.value.code == 2 and len(lines) == 1 and message in lines[0], lines
    assert evaluate.main([*argv, "--step-scale", "2"]) == 0
    line = capsys.readouterr().out.strip()
    saved = policy_io.load_policies(out, "ppo")
    act = policy_io.load_policy(out, "ppo", seed=1, step_scale=2.0, deterministic=True)
    returns, _ = jax.jit(lambda k: evaluate_policy(k, saved.env, saved.env_params, act, 4))(jax.random.PRNGKey(0))
    expected = f"CartPole-v0 ppo (seed=1, step_scale=2, deterministic): 4 episodes, return {np.mean(returns):.1f} "
    assert line.startswith(expected), line
