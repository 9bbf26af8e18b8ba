"""Configuration of the RIS learners, and its validation.

``TrainConfig`` holds what fixes the compiled program's shape (static: env,
widths, step counts, modes). ``HyperParams`` holds what a sweep varies
(beta, gap, learning rates): traced leaves, so ``jax.vmap`` over them needs no
recompilation.

Every check raises ``ConfigError`` (a ``ValueError``) naming the field, the
bad value and what is allowed, before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import flax.struct
import jax.numpy as jnp

from ris_jax.behaviour import BEHAVIOUR_MODES
from ris_jax.errors import ConfigError
from ris_jax.natural_gradient import STRUCTURES as FISHER_STRUCTURES
from ris_jax.networks import ACTIVATIONS
from ris_jax.weights import WEIGHT_FORMS, WEIGHT_KINDS

__all__ = ["ConfigError", "HyperParams", "TrainConfig", "check_traced", "config_to_dict", "validate_beta"]

ALGORITHMS = ("ris-off-pac", "ris-off-pnac")
ACTOR_OPTIMIZERS = ("adam", "sgd")


def _choice(field: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{field}={value!r} is not allowed; choose one of {list(allowed)}")


def _positive(field: str, value: Any, *, integer: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
    if integer:
        ok = ok and isinstance(value, int)
    if not ok:
        kind = "a positive integer" if integer else "a positive finite number"
        raise ConfigError(f"{field}={value!r} is not allowed; it must be {kind}")


def _in_unit_interval(field: str, value: Any, *, open_right: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and 0.0 <= value and (value < 1.0 if open_right else value <= 1.0)
    if not ok:
        interval = "[0, 1)" if open_right else "[0, 1]"
        raise ConfigError(f"{field}={value!r} is not allowed; it must lie in {interval}")


def validate_beta(beta: Any, field: str = "beta") -> float:
    """Check one beta value (a Python number in [0, 1], not NaN) and return it as float."""
    _in_unit_interval(field, beta)
    return float(beta)


# The allowed range of every traced field of HyperParams: one place for TrainConfig and the grid's axes.
_TRACED_CHECKS = {
    "beta": _in_unit_interval,
    "gap": _in_unit_interval,
    "actor_lr": _positive,
    "critic_lr": _positive,
    "behaviour_lr": _positive,
    "fisher_lr": lambda field, value: _in_unit_interval(field, value, open_right=True),
    "fisher_damping": lambda field, value: _in_unit_interval(field, value, open_right=True),
}


def check_traced(name: str, value: Any, field: str | None = None) -> None:
    """Raise ``ConfigError`` unless ``value`` is allowed for the traced field ``name`` (reported as ``field``)."""
    _TRACED_CHECKS[name](field or name, value)


def config_to_dict(config: Any) -> dict[str, Any]:
    """A config dataclass as JSON-ready values (tuples as lists), for fingerprints and config.json."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


@flax.struct.dataclass
class HyperParams:
    """The traced knobs of one run: a sweep vmaps over any of them."""

    beta: Any
    gap: Any
    actor_lr: Any
    critic_lr: Any
    behaviour_lr: Any
    fisher_lr: Any
    fisher_damping: Any


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static configuration of one RIS-off-PAC / RIS-off-PNAC run.

    Attributes:
      algo: ``ris-off-pac`` (Algorithm 1) or ``ris-off-pnac`` (Algorithm 2).
      env: an ``envs`` name, e.g. ``CartPole-v1``.
      env_overrides: ``((field, value), ...)`` replacing fields of the env params.
      total_steps: environment steps per run, summed over the parallel envs.
      num_envs: parallel environments per run; each update uses one transition
        from each (``num_envs = 1`` is the paper exactly).
      gamma: discount.
      weight: ``ris`` (the paper), ``is`` (ordinary ratio), ``truncated-is`` or
        ``none`` (no correction).
      form: RIS weight form, ``paper`` (eq. 4) or ``exact`` (Yamada et al.).
      max_weight: truncation level of ``truncated-is``.
      behaviour: ``mixture``, ``learned`` or ``fixed`` (see ``ris_jax.behaviour``).
      beta, gap, actor_lr, critic_lr, behaviour_lr, fisher_lr: defaults of the
        traced ``HyperParams``. ``fisher_lr`` is the step of the inverse-Fisher
        recursion (alpha of Bhatnagar et al. eq. 26), used by ``ris-off-pnac``.
        ``fisher_damping`` pulls the inverse Fisher towards I, a rate per
        score applied once per update compounded over its N scores,
        1 - (1 - fisher_damping)^N (``ris_jax.natural_gradient``); 0 is the paper's recursion exactly,
        which lets G^-1 grow like (1 - alpha)^-t along directions no score
        excites (the softmax shift, dead units). A value above ``fisher_lr``
        keeps it bounded.
      fisher_structure: ``full`` (the paper's per-sample Sherman-Morrison
        recursion, its N samples folded in by one exact batched update),
        ``woodbury`` (the mean outer product, one recursion step per update), ``block`` (one
        block per parameter leaf) or ``unit`` (one block per output unit, for
        large actors such as Humanoid's: 5.8 MB per run instead of 160 MB).
      actor_optimizer: ``adam`` (the paper) or ``sgd``; receives the (natural) gradient.
      max_grad_norm: global-norm clipping of each update, 0 for none.
      hidden_sizes / activation: actor and critic; behaviour_hidden_sizes /
        behaviour_activation: the behaviour network (paper: 24 CReLU units).
      normalize_observations: running mean/std normalisation of observations.
      num_logs: logging chunks per run (one evaluation at the end of each).
      eval_episodes: evaluation episodes of pi per chunk.
      recent_episodes: size of the buffer of recent behaviour-episode returns.
    """

    algo: str = "ris-off-pac"
    env: str = "CartPole-v1"
    env_overrides: tuple[tuple[str, Any], ...] = ()
    total_steps: int = 200_000
    num_envs: int = 16
    gamma: float = 0.99
    weight: str = "ris"
    form: str = "paper"
    max_weight: float = 1.0
    behaviour: str = "mixture"
    beta: float = 0.5
    gap: float = 0.3
    actor_lr: float = 1e-3
    critic_lr: float = 5e-3
    behaviour_lr: float = 1e-3
    fisher_lr: float = 0.01
    fisher_damping: float = 0.02
    fisher_structure: str = "full"
    actor_optimizer: str = "adam"
    max_grad_norm: float = 0.0
    hidden_sizes: tuple[int, ...] = (24,)
    activation: str = "relu"
    behaviour_hidden_sizes: tuple[int, ...] = (24,)
    behaviour_activation: str = "crelu"
    normalize_observations: bool = False
    num_logs: int = 20
    eval_episodes: int = 10
    recent_episodes: int = 100

    @property
    def num_updates(self) -> int:
        """Updates per run: one per step of the ``num_envs`` parallel envs."""
        return self.total_steps // self.num_envs

    @property
    def updates_per_log(self) -> int:
        return self.num_updates // self.num_logs

    @property
    def env_steps(self) -> int:
        """Environment steps a run really takes (``total_steps`` rounded down to whole chunks)."""
        return self.updates_per_log * self.num_logs * self.num_envs

    def hyperparams(self, **overrides: Any) -> HyperParams:
        """The default traced knobs, with ``overrides`` (e.g. ``beta=0.3``)."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(HyperParams)}
        values.update(overrides)
        return HyperParams(**{k: jnp.asarray(v, jnp.float32) for k, v in values.items()})

    def validate(self) -> TrainConfig:
        """Raise ``ConfigError`` on the first bad field; return ``self`` when all are good."""
        import envs  # local: envs imports nothing of ris_jax, keep the dependency one-way

        _choice("algo", self.algo, ALGORITHMS)
        if self.env not in envs.registered():
            raise ConfigError(f"env={self.env!r} is not known; choose one of {list(envs.registered())}")
        for field in ("total_steps", "num_envs", "num_logs", "eval_episodes", "recent_episodes"):
            _positive(field, getattr(self, field), integer=True)
        for field in _TRACED_CHECKS:
            check_traced(field, getattr(self, field))
        _positive("max_weight", self.max_weight)
        _in_unit_interval("gamma", self.gamma)
        _choice("weight", self.weight, WEIGHT_KINDS)
        _choice("form", self.form, WEIGHT_FORMS)
        _choice("behaviour", self.behaviour, BEHAVIOUR_MODES)
        _choice("fisher_structure", self.fisher_structure, FISHER_STRUCTURES)
        _choice("actor_optimizer", self.actor_optimizer, ACTOR_OPTIMIZERS)
        _choice("activation", self.activation, tuple(ACTIVATIONS))
        _choice("behaviour_activation", self.behaviour_activation, tuple(ACTIVATIONS))
        if not (
            isinstance(self.max_grad_norm, (int, float))
            and math.isfinite(self.max_grad_norm)
            and self.max_grad_norm >= 0
        ):
            raise ConfigError(f"max_grad_norm={self.max_grad_norm!r} is not allowed; it must be >= 0 (0 = no clipping)")
        for field in ("hidden_sizes", "behaviour_hidden_sizes"):
            sizes = getattr(self, field)
            if not (isinstance(sizes, tuple) and sizes and all(isinstance(s, int) and s > 0 for s in sizes)):
                raise ConfigError(
                    f"{field}={sizes!r} is not allowed; it must be a non-empty tuple of positive integers"
                )
        if self.updates_per_log < 1:
            raise ConfigError(
                f"total_steps={self.total_steps} is too small for num_envs={self.num_envs} and "
                f"num_logs={self.num_logs}; it must be at least num_envs * num_logs = {self.num_envs * self.num_logs}"
            )
        try:
            envs.make(self.env, **dict(self.env_overrides))
        except (TypeError, ValueError) as err:
            raise ConfigError(
                f"env_overrides={self.env_overrides!r} is not allowed for env={self.env!r}: {err}"
            ) from None
        return self
