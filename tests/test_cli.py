"""Command lines generated from the config dataclasses (``ris_jax.run.cli``) and the fields' static/traced marks.

Nothing here compiles: these are checks of parsing and validation only.
"""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from ris_jax.commands import gap_factor, stable_learning, sweep_beta
from ris_jax.learners import registry
from ris_jax.learners.baselines import A2CConfig, PGConfig, PPOConfig, SACConfig
from ris_jax.learners.config import TRACED_FIELDS, ConfigError, HyperParams, TrainConfig
from ris_jax.learners.fields import traced_names
from ris_jax.run import cli


def _parser(defaults, **kwargs) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(exit_on_error=False)
    cli.add_options(p, defaults, **kwargs)
    return p


def test_every_field_has_a_help_text_and_a_flag():
    p = _parser(TrainConfig())
    flags = {option for action in p._actions for option in action.option_strings}
    for field in dataclasses.fields(TrainConfig):
        assert field.metadata["help"], field.name
        assert cli.flag(field.name) in flags, field.name
    help_text = " ".join(p.format_help().split())
    for field in dataclasses.fields(TrainConfig):
        # argparse rewraps the text; compare with the whitespace collapsed
        assert " ".join(field.metadata["help"].split()) in help_text, field.name


def test_flags_parse_to_the_config_built_by_hand():
    argv = (
        "--env PendulumDiscrete-v1 --env-overrides num_torques=7 max_steps_in_episode=100 --total-steps 4096 "
        "--gamma 0.9 --form exact --hidden-sizes 32 16 --normalize-observations --fisher-damping 0 --algo ris-off-pnac"
    ).split()
    args = _parser(TrainConfig()).parse_args(argv)
    by_hand = TrainConfig(
        algo="ris-off-pnac",
        env="PendulumDiscrete-v1",
        env_overrides=(("num_torques", 7), ("max_steps_in_episode", 100)),
        total_steps=4096,
        gamma=0.9,
        form="exact",
        hidden_sizes=(32, 16),
        normalize_observations=True,
        fisher_damping=0.0,
    )
    assert dataclasses.replace(TrainConfig(), **cli.given(args, TrainConfig)) == by_hand


@pytest.mark.parametrize("entry", registry.REGISTRY, ids=lambda e: e.config_class.__name__)
def test_every_registered_config_is_on_marked_fields_with_a_generated_command_line(entry):
    p = _parser(entry.config_class())
    flags = {option for action in p._actions for option in action.option_strings}
    for field in dataclasses.fields(entry.config_class):
        assert "traced" in field.metadata and field.metadata["help"], field.name
        assert field.metadata["check"] is not None or field.name == "env", field.name  # env: built, in __post_init__
        assert cli.flag(field.name) in flags, field.name


@pytest.mark.parametrize(
    "config_class, argv, by_hand",
    [
        (A2CConfig, "--optimizer adam --rmsprop-decay 0.9 --num-envs 4", dict(optimizer="adam", rmsprop_decay=0.9, num_envs=4)),
        (PPOConfig, "--no-anneal-lr --gae-lambda 0.9 --num-minibatches 8", dict(anneal_lr=False, gae_lambda=0.9, num_minibatches=8)),
        (PGConfig, "--no-use-baseline --rollout-length 600", dict(use_baseline=False, rollout_length=600)),
        (SACConfig, "--target-entropy -0.5 --learning-starts 0 --tau 1", dict(target_entropy=-0.5, learning_starts=0, tau=1.0)),
    ],
)  # fmt: skip
def test_a_baseline_command_line_parses_to_the_config_built_by_hand(config_class, argv, by_hand):
    args = _parser(config_class()).parse_args(argv.split())
    assert dataclasses.replace(config_class(), **cli.given(args, config_class)) == config_class(**by_hand)


def test_only_the_flags_given_are_reported():
    args = _parser(TrainConfig(form="exact")).parse_args(["--num-envs", "4", "--no-normalize-observations"])
    assert cli.given(args, TrainConfig) == {"num_envs": 4, "normalize_observations": False}
    assert cli.given(_parser(TrainConfig()).parse_args([]), TrainConfig) == {}


def test_help_shows_the_defaults_given():
    text = " ".join(_parser(TrainConfig(form="exact", hidden_sizes=(8, 8))).format_help().split())
    assert "(default: exact)" in text and "(default: 8 8)" in text and "(default: none)" in text


def test_excluded_fields_have_no_flag():
    p = _parser(TrainConfig(), exclude=("algo", "beta"))
    args, unknown = p.parse_known_args(["--beta", "0.5", "--gap", "0.1"])
    assert unknown == ["--beta", "0.5"] and cli.given(args, TrainConfig) == {"gap": 0.1}


def test_a_field_with_no_command_line_form_is_refused():
    @dataclasses.dataclass(frozen=True)
    class Odd:
        mapping: dict = dataclasses.field(default_factory=dict)

    with pytest.raises(TypeError, match="mapping"):
        _parser(Odd())


def test_bad_pair_is_an_argparse_error():
    with pytest.raises(argparse.ArgumentError, match="FIELD=VALUE"):
        _parser(TrainConfig()).parse_args(["--env-overrides", "num_torques"])


def test_traced_fields_are_the_hyperparams():
    assert TRACED_FIELDS == traced_names(TrainConfig)
    assert TRACED_FIELDS == ("beta", "gap", "actor_lr", "critic_lr", "behaviour_lr", "fisher_lr", "fisher_damping")
    assert tuple(f.name for f in dataclasses.fields(HyperParams)) == TRACED_FIELDS
    hyper = TrainConfig(beta=0.25, gap=0.5).hyperparams(actor_lr=0.1)
    assert (float(hyper.beta), float(hyper.gap), float(hyper.actor_lr)) == (0.25, 0.5, pytest.approx(0.1))


@pytest.mark.parametrize(
    "field, value",
    [("beta", -0.5), ("gap", 1.5), ("fisher_lr", 1.0), ("num_logs", 0), ("form", "smooth"), ("hidden_sizes", ())],
)
def test_a_bad_value_is_refused_at_construction(field, value):
    with pytest.raises(ConfigError, match=f"^{field}="):
        TrainConfig(**{field: value})


@pytest.mark.parametrize("script", [sweep_beta, gap_factor, stable_learning])
def test_every_learner_script_spells_the_shared_options_the_same(script, capsys):
    with pytest.raises(SystemExit):
        script.parse_args(["--help"])
    text = capsys.readouterr().out
    for option in ("--seeds", "--segments", "--quiet", "--out", "--algos", "--total-steps", "--num-envs"):
        assert option in text, (script.__name__, option)
    for old in ("--sims", "--no-progress", "--hidden ", "--num-torques"):
        assert old not in text, (script.__name__, old)
