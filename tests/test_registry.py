"""The one registry of learners, the one learner type and the one environment description.

Nothing here compiles: the learners are traced only (``jax.eval_shape``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ris_jax.learners import environment, loop, registry, train
from ris_jax.learners.baselines import A2CConfig, PGConfig, PPOConfig, SACConfig
from ris_jax.learners.config import STEP_SIZES, TRACED_FIELDS, ConfigError, HyperParams, TrainConfig
from ris_jax.run import grid as grid_lib

TINY = {
    TrainConfig: dict(total_steps=64, num_envs=4, num_logs=2, hidden_sizes=(4,)),
    A2CConfig: dict(total_steps=64, num_envs=2, rollout_length=4, num_logs=2, hidden_sizes=(4,)),
    PPOConfig: dict(total_steps=64, num_envs=2, rollout_length=8, num_minibatches=2, num_logs=2, hidden_sizes=(4,)),
    PGConfig: dict(
        env_overrides=(("max_steps_in_episode", 8),),
        total_steps=64,
        num_envs=2,
        rollout_length=8,
        num_logs=2,
        hidden_sizes=(4,),
    ),  # fmt: skip
    SACConfig: dict(total_steps=64, num_logs=2, learning_starts=8, batch_size=4, buffer_size=32, hidden_sizes=(4,)),
}


def test_every_config_class_is_registered_once_and_every_name_finds_it():
    classes = [entry.config_class for entry in registry.REGISTRY]
    assert sorted(classes, key=lambda c: c.__name__) == sorted(TINY, key=lambda c: c.__name__)
    assert registry.names() == ["ris-off-pac", "ris-off-pnac", "a3c", "ppo", "pg", "sac"]
    for name in registry.names():
        assert name in registry.by_name(name).names


@pytest.mark.parametrize("config_class", list(TINY), ids=lambda c: c.__name__)
def test_the_registered_factory_gives_one_learner_type_whose_init_takes_the_registered_hyper(config_class):
    config = config_class(**TINY[config_class])
    learner = registry.make_learner(config)
    assert isinstance(learner, loop.Learner) and learner.config is config
    hyper = registry.hyper(config, 3, step_scale=jnp.asarray([0.5, 1.0, 2.0], jnp.float32))
    assert isinstance(hyper, registry.entry(config).hyper_type)
    keys = jax.ShapeDtypeStruct((3, 2), jnp.uint32)
    states = jax.eval_shape(jax.vmap(learner.init), keys, hyper)
    assert states.update.shape == (3,)
    assert learner.policy is not None and learner.act is not None  # every learner's policy is saved and acts
    assert learner.pieces  # every learner names the parts of its update


def test_hyperparams_for_runs_are_the_config_values_with_the_axes_and_the_step_scale():
    config = TrainConfig(beta=0.25, actor_lr=3e-3, critic_lr=7e-3)
    betas = np.asarray([0.0, 0.5, 1.0], np.float32)
    scales = np.asarray([0.5, 1.0, 3.0], np.float32)
    hyper = registry.hyper(config, 3, {"beta": betas}, jnp.asarray(scales))
    np.testing.assert_array_equal(np.asarray(hyper.beta), betas)
    for name in STEP_SIZES:
        expected = scales * np.float32(getattr(config, name))  # float32, as the program multiplies
        np.testing.assert_array_equal(np.asarray(getattr(hyper, name)), expected, err_msg=name)
    for name in set(TRACED_FIELDS) - {"beta", *STEP_SIZES}:
        np.testing.assert_array_equal(np.asarray(getattr(hyper, name)), np.full(3, getattr(config, name), np.float32))
    assert registry.hyper(config) == config.hyperparams()


def test_a_baseline_takes_a_step_scale_or_nothing_and_no_traced_field():
    config = PPOConfig()
    assert registry.hyper(config) is None and registry.traced_fields(config) == ()
    assert registry.step_sizes(config) == {"learning_rate": config.learning_rate}
    with pytest.raises(ConfigError, match="PPOConfig has no traced field"):
        registry.hyper(config, 2, {"beta": np.zeros(2, np.float32)})
    with pytest.raises(ConfigError, match=r"axes: 'beta' is not a traced field; choose from \['step_scale'\]"):
        grid_lib.Grid(config, {"beta": (0.0, 1.0)})


def test_a_value_that_is_no_registered_config_is_refused():
    with pytest.raises(ConfigError, match="config of type dict is no learner's config"):
        registry.entry({})
    with pytest.raises(ConfigError, match=r"learner 'dqn' is not known; choose one of \['ris-off-pac'"):
        registry.by_name("dqn")


def test_an_entry_is_checked_when_it_is_made():
    with pytest.raises(ConfigError, match="step_sizes=.*'lr'.* are not all its fields"):
        registry.Registered(PPOConfig, PPOConfig, loop.StepScale, ("ppo2",), ("lr",))
    with pytest.raises(ConfigError, match="has no for_runs"):
        registry.Registered(PPOConfig, PPOConfig, dict, ("ppo2",), ("learning_rate",))


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"beta": 2.0}, r"^beta=2\.0 is not allowed; it must lie in \[0, 1\]$"),
        ({"beta": float("nan")}, r"^beta=nan is not allowed; it must lie in \[0, 1\]$"),
        ({"beta": -1}, r"^beta=-1 is not allowed; it must lie in \[0, 1\]$"),
        ({"actor_lr": float("inf")}, r"^actor_lr=inf is not allowed; it must be a positive finite number$"),
        ({"gap": np.asarray([0.1, 1.5])}, r"^gap=1\.5 is not allowed"),
        ({"num_envs": 4}, r"^hyperparams: 'num_envs' is not a traced field; choose from \['beta'"),
    ],
)
def test_hyperparams_refuses_a_concrete_value_its_field_does_not_allow(overrides, message):
    with pytest.raises(ConfigError, match=message):
        TrainConfig().hyperparams(**overrides)


def test_hyperparams_takes_traced_values_as_the_readme_example_does():
    betas = jnp.asarray([0.0, 0.5, 1.0])
    hyper = jax.vmap(lambda b: TrainConfig().hyperparams(beta=b))(betas)
    np.testing.assert_array_equal(np.asarray(hyper.beta), np.asarray(betas, np.float32))
    assert isinstance(hyper, HyperParams) and hyper.gap.shape == (3,)


def test_every_learner_describes_its_environment_with_the_one_cached_description():
    sac, ris = SACConfig(), TrainConfig(env="Pendulum-v1")
    assert sac.environment is ris.environment is environment.describe("Pendulum-v1", ())
    assert train.build_model(ris).environment is sac.environment
    described = sac.environment
    np.testing.assert_array_equal(described.action_low, [-2.0])
    np.testing.assert_array_equal(described.action_high, [2.0])
    assert (described.obs_dim, described.max_steps, described.discrete) == (3, 200, False)
    np.testing.assert_array_equal(np.asarray(described.env_action(jnp.asarray([-3.0]))), [-2.0])


@pytest.mark.parametrize("config_class", [TrainConfig, PPOConfig, SACConfig], ids=lambda c: c.__name__)
def test_a_bad_environment_gets_the_same_error_from_every_config(config_class):
    env = "Pendulum-v1"
    with pytest.raises(ConfigError, match=r"^env='Foo' is not known; choose one of \['CartPole-v0'"):
        config_class(env="Foo")
    with pytest.raises(
        ConfigError, match=r"^env_overrides=\(\('no_such_field', 1\),\) is not allowed for env='Pendulum-v1': "
    ):
        config_class(env=env, env_overrides=(("no_such_field", 1),))
