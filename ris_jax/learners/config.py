"""Configuration of the RIS learners: one frozen dataclass, each field marked static or traced.

``TrainConfig`` is the whole configuration of a RIS-off-PAC / RIS-off-PNAC
run. Its ``static`` fields fix the compiled program (env, widths, step
counts, modes); its ``traced`` fields (beta, gap, learning rates, the Fisher
rate and damping) enter the program as float32 values, gathered in
``HyperParams``, so ``jax.vmap`` over any of them needs no recompilation
(``ris_jax.run.grid``). ``HyperParams`` has one leaf per traced field, in the
same order (checked at import); its values are the config's unless a grid
axis replaces them.

A ``TrainConfig`` is validated once, at construction (``__post_init__``):
every check raises ``ConfigError`` (a ``ValueError``) naming the field, the
bad value and what is allowed, before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from ris_jax.core.errors import ConfigError
from ris_jax.core.natural_gradient import STRUCTURES as FISHER_STRUCTURES
from ris_jax.core.networks import ACTIVATIONS
from ris_jax.core.weights import WEIGHT_FORMS, WEIGHT_KINDS
from ris_jax.learners.behaviour import BEHAVIOUR_MODES
from ris_jax.learners.fields import (
    RunFields,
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

__all__ = [
    "ConfigError",
    "HyperParams",
    "STEP_SIZES",
    "TRACED_FIELDS",
    "TrainConfig",
    "config_to_dict",
]

ALGORITHMS = ("ris-off-pac", "ris-off-pnac")
ACTOR_OPTIMIZERS = ("adam", "sgd")


def config_to_dict(config: Any) -> dict[str, Any]:
    """A config dataclass as JSON-ready values (tuples as lists), for fingerprints and config.json."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def _as_tuples(value: Any) -> Any:
    return tuple(_as_tuples(v) for v in value) if isinstance(value, list) else value


def config_from_dict(config_class: type, values: Mapping[str, Any]) -> Any:
    """The ``config_class`` instance that ``config_to_dict`` wrote (JSON lists back to tuples), validated at
    construction; ``ConfigError`` naming the values that are not its fields (saved by another version)."""
    unknown = sorted(set(values) - {field.name for field in dataclasses.fields(config_class)})
    if unknown:
        raise ConfigError(
            f"config fields {unknown} are not fields of {config_class.__name__} (saved by another version?)"
        )
    return config_class(**{name: _as_tuples(value) for name, value in values.items()})


@dataclasses.dataclass(frozen=True)
class TrainConfig(RunFields):
    """Configuration of one RIS-off-PAC / RIS-off-PNAC run (each field's ``help`` says what it is).

    ``fisher_damping`` pulls the inverse Fisher towards I, a rate per score
    applied once per update compounded over its N scores, 1 - (1 -
    fisher_damping)^N (``ris_jax.core.natural_gradient``); 0 is the paper's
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
        "mixture", "behaviour policy: mixture, learned or fixed (ris_jax.learners.behaviour)", choices=BEHAVIOUR_MODES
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
        super().__post_init__()
        if self.updates_per_log < 1:
            raise ConfigError(
                f"total_steps={self.total_steps} is too small for num_envs={self.num_envs} and "
                f"num_logs={self.num_logs}; it must be at least num_envs * num_logs = {self.num_envs * self.num_logs}"
            )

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
        """The traced fields as float32 ``HyperParams``, with ``overrides`` (e.g. ``beta=0.3``).

        A concrete override (a number or an array of numbers) must be allowed
        for its field, else ``ConfigError`` names the field and the value; a
        traced one (inside ``jax.vmap``/``jit``) cannot be looked at here, so
        it is the caller's to check (``ris_jax.run.grid.Grid`` checks its axes).
        """
        for name, value in overrides.items():
            if name not in TRACED_FIELDS:
                raise ConfigError(f"hyperparams: {name!r} is not a traced field; choose from {list(TRACED_FIELDS)}")
            if not isinstance(value, jax.core.Tracer):
                for number in np.asarray(value).reshape(-1).tolist():
                    check_value(TrainConfig, name, number)
        values = {name: getattr(self, name) for name in TRACED_FIELDS}
        values.update(overrides)
        return HyperParams(**{k: jnp.asarray(v, jnp.float32) for k, v in values.items()})


TRACED_FIELDS = traced_names(TrainConfig)


STEP_SIZES = ("actor_lr", "critic_lr")
"""The traced fields that a grid's ``step_scale`` multiplies (``ris_jax.run.grid.STEP_SCALE``)."""


@flax.struct.dataclass
class HyperParams:
    """The traced values of a run (or, with a leading ``[num_runs]`` axis, of many): one float32 leaf per
    traced field of ``TrainConfig``, in its order."""

    beta: Any
    gap: Any
    actor_lr: Any
    critic_lr: Any
    behaviour_lr: Any
    fisher_lr: Any
    fisher_damping: Any

    @classmethod
    def for_runs(
        cls,
        config: TrainConfig,
        num_runs: int | None = None,
        values: Mapping[str, Any] | None = None,
        step_scale: Any = None,
    ) -> HyperParams:
        """The hyperparameters of ``num_runs`` runs of ``config`` (None: one run, scalar leaves).

        ``values``: ``{field: [num_runs] float32}`` replacing the config's values
        (a grid's axes, checked by the grid); ``step_scale`` (``[num_runs]``)
        multiplies the ``STEP_SIZES``.
        """
        hyper = config.hyperparams()
        if num_runs is not None:
            hyper = jax.tree.map(lambda leaf: jnp.full((num_runs,), leaf), hyper)
        hyper = hyper.replace(**{k: jnp.asarray(v, jnp.float32) for k, v in (values or {}).items()})
        if step_scale is None:
            return hyper
        return hyper.replace(**{name: step_scale * getattr(hyper, name) for name in STEP_SIZES})


if tuple(field.name for field in dataclasses.fields(HyperParams)) != TRACED_FIELDS:
    raise TypeError(f"HyperParams must have one leaf per traced field of TrainConfig: {TRACED_FIELDS}")
