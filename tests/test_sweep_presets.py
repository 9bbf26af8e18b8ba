"""`sweep_beta.py --preset`: what each preset resolves to, before anything compiles."""

from __future__ import annotations

from ris_jax.commands import sweep_beta


def _config(*argv: str):
    return sweep_beta.build_spec(sweep_beta.parse_args(list(argv))).config


def test_default_sweep_is_the_regime_maps_uniform_behaviour_with_the_exact_weight_at_100k_steps():
    config = _config()
    assert (config.form, config.behaviour, config.gap, config.total_steps) == ("exact", "mixture", 1.0, 100_000)
    assert config.actor_optimizer == "adam" and config.fisher_damping == 0.02


def test_paper_preset_is_the_paper_as_written():
    config = _config("--preset", "paper")
    assert (config.behaviour, config.behaviour_activation, config.form) == ("learned", "crelu", "paper")
    assert config.fisher_damping == 0.0 and config.actor_optimizer == "sgd"
    assert config.fisher_lr == config.actor_lr  # Algorithm 2: one step size for both


def test_explicit_options_override_the_preset():
    config = _config("--preset", "paper", "--fisher-lr", "0.05", "--actor-lr", "0.01", "--form", "exact")
    assert (config.fisher_lr, config.actor_lr, config.form, config.behaviour) == (0.05, 0.01, "exact", "learned")
    assert _config("--preset", "paper", "--actor-lr", "0.02").fisher_lr == 0.02
