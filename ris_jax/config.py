"""Configuration of the RIS learners: one frozen dataclass, each field marked static or traced.

``TrainConfig`` is the whole configuration of a RIS-off-PAC / RIS-off-PNAC
run. Its ``static`` fields fix the compiled program (env, widths, step
counts, modes); its ``traced`` fields (beta, gap, learning rates, the Fisher
rate and damping) enter the program as float32 values, gathered in
``HyperParams``, so ``jax.vmap`` over any of them needs no recompilation
(``ris_jax.grid``). Each traced field is declared once, here: ``HyperParams``
is built from them, and its values are the config's unless a grid axis
replaces them.

A ``TrainConfig`` is validated once, at construction (``__post_init__``):
every check raises ``ConfigError`` (a ``ValueError``) naming the field, the
bad value and what is allowed, before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Any

import flax.struct
import jax.numpy as jnp

from ris_jax.behaviour import BEHAVIOUR_MODES
from ris_jax.errors import ConfigError
from ris_jax.fields import (
    RunFields,
    check_fields,
    check_flag,
    check_non_negative,
    check_positive,
    check_sizes,
    check_unit_interval,
    check_unit_interval_open_right,
    check_value,
    redefault,
    static,
    traced,
    traced_names,
)
from ris_jax.natural_gradient import STRUCTURES as FISHER_STRUCTURES
from ris_jax.networks import ACTIVATIONS
from ris_jax.weights import WEIGHT_FORMS, WEIGHT_KINDS

__all__ = ["ConfigError", "HyperParams", "TRACED_FIELDS", "TrainConfig", "check_traced", "config_to_dict"]

ALGORITHMS = ("ris-off-pac", "ris-off-pnac")
ACTOR_OPTIMIZERS = ("adam", "sgd")


@functools.lru_cache(maxsize=64)
def _env_problem(env: str, overrides: tuple[tuple[str, Any], ...]) -> str | None:
    """Why ``envs.make(env, **overrides)`` fails, or None; cached, as building Humanoid takes seconds."""
    import envs

    try:
        envs.make(env, **dict(overrides))
    except (TypeError, ValueError) as err:
        return str(err)
    return None


def config_to_dict(config: Any) -> dict[str, Any]:
    """A config dataclass as JSON-ready values (tuples as lists), for fingerprints and config.json."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


@dataclasses.dataclass(frozen=True)
class TrainConfig(RunFields):
    """Configuration of one RIS-off-PAC / RIS-off-PNAC run (each field's ``help`` says what it is).

    ``fisher_damping`` pulls the inverse Fisher towards I, a rate per score
    applied once per update compounded over its N scores, 1 - (1 -
    fisher_damping)^N (``ris_jax.natural_gradient``); 0 is the paper's
    recursion exactly, which lets G^-1 grow like (1 - alpha)^-t along
    directions no score excites (the softmax shift, dead units). A value
    above ``fisher_lr`` keeps it bounded.
    """

    num_envs: int = redefault(
        RunFields,
        "num_envs",
        16,
        "parallel environments per run; each update uses one transition from each (1 = the paper's online updates)",
    )
    algo: str = static("ris-off-pac", "ris-off-pac (Algorithm 1) or ris-off-pnac (Algorithm 2)", choices=ALGORITHMS)
    weight: str = static(
        "ris", "importance weight: ris (the paper), is, truncated-is or none (no correction)", choices=WEIGHT_KINDS
    )
    form: str = static(
        "paper",
        "RIS weight form: paper (eq. 4) or exact (Yamada et al.'s relative density ratio)",
        choices=WEIGHT_FORMS,
    )
    max_weight: float = static(1.0, "truncation level of weight truncated-is", check=check_positive)
    behaviour: str = static(
        "mixture", "behaviour policy: mixture, learned or fixed (ris_jax.behaviour)", choices=BEHAVIOUR_MODES
    )
    beta: float = traced(0.5, "RIS smoothing parameter beta in [0, 1]", check=check_unit_interval)
    gap: float = traced(
        0.3, "gap factor g of the mixture behaviour b = (1-g) pi + g uniform", check=check_unit_interval
    )
    actor_lr: float = traced(1e-3, "step of the actor's optimizer", check=check_positive)
    critic_lr: float = traced(5e-3, "Adam step of the critic", check=check_positive)
    behaviour_lr: float = traced(1e-3, "Adam step of a learned behaviour network", check=check_positive)
    fisher_lr: float = traced(
        0.01,
        "step alpha of the inverse-Fisher recursion (Bhatnagar et al. eq. 26), in [0, 1); ris-off-pnac",
        check=check_unit_interval_open_right,
    )
    fisher_damping: float = traced(
        0.02,
        "pull of the inverse Fisher towards I per score, in [0, 1), applied once per update compounded over "
        "its scores; 0 = the paper's recursion",
        check=check_unit_interval_open_right,
    )
    fisher_structure: str = static(
        "full",
        "inverse Fisher: full (the paper's per-sample recursion, a batch folded in by one exact update), "
        "woodbury (the batch mean, one recursion step per update), block (one block per parameter leaf) or "
        "unit (one block per output unit, for large actors such as Humanoid's)",
        choices=FISHER_STRUCTURES,
    )
    actor_optimizer: str = static(
        "adam",
        "optimizer of the actor, adam (the paper) or sgd; it receives the (natural) gradient",
        choices=ACTOR_OPTIMIZERS,
    )
    max_grad_norm: float = static(0.0, "global-norm clipping of each update, 0 for none", check=check_non_negative)
    behaviour_hidden_sizes: tuple[int, ...] = static(
        (24,), "hidden layer widths of a learned or fixed behaviour network (paper: 24 CReLU units)", check=check_sizes
    )
    behaviour_activation: str = static("crelu", "activation of the behaviour network", choices=tuple(ACTIVATIONS))
    normalize_observations: bool = static(False, "running mean/std normalisation of observations", check=check_flag)

    def __post_init__(self):
        check_fields(self)
        if self.updates_per_log < 1:
            raise ConfigError(
                f"total_steps={self.total_steps} is too small for num_envs={self.num_envs} and "
                f"num_logs={self.num_logs}; it must be at least num_envs * num_logs = {self.num_envs * self.num_logs}"
            )
        problem = _env_problem(self.env, self.env_overrides)
        if problem is not None:
            raise ConfigError(f"env_overrides={self.env_overrides!r} is not allowed for env={self.env!r}: {problem}")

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
        """The traced fields as float32 ``HyperParams``, with ``overrides`` (e.g. ``beta=0.3``)."""
        values = {name: getattr(self, name) for name in TRACED_FIELDS}
        values.update(overrides)
        return HyperParams(**{k: jnp.asarray(v, jnp.float32) for k, v in values.items()})


TRACED_FIELDS = traced_names(TrainConfig)


def check_traced(name: str, value: Any, field: str | None = None) -> None:
    """Raise ``ConfigError`` unless ``value`` is allowed for the traced field ``name`` (reported as ``field``)."""
    check_value(TrainConfig, name, value, field)


# The traced values of one run (or, with a leading axis, of many): a pytree with one leaf per traced
# field of TrainConfig, built from those fields so that each is declared once.
HyperParams = flax.struct.dataclass(
    type(
        "HyperParams",
        (),
        {
            "__module__": __name__,
            "__doc__": "The traced values of a run, one leaf per traced field of ``TrainConfig``: "
            + ", ".join(TRACED_FIELDS)
            + ".",
            "__annotations__": dict.fromkeys(TRACED_FIELDS, "Any"),
        },
    )
)
