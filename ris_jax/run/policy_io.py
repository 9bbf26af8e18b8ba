"""Trained policies as outputs: the final parameters of every run of a grid, saved and loaded again.

When a grid (``ris_jax.run.grid``) of any learner finishes with an output folder,
the parameters pi acts with (``Learner.policy``: the actor's parameters and the
observation statistics) of ALL its runs are saved, stacked on the runs axis, in

- ``<folder>/policies/<name>/final/``: an orbax checkpoint of the stacked
  policy pytree (leading axis: the grid's runs, in grid order);
- ``<folder>/policies/<name>/policy.json``: written last and atomically: the
  exact configuration (so that ``load_policy`` rebuilds the network without the
  user passing it), the environment, the kind of policy, the axes and seeds,
  the axis values and seed of every run, the grid's fingerprint, the checksum
  of ``final/`` (``store.folder_checksum``) and its own (``store.save_json``).

Both checksums are verified on every load: ``load_policies`` refuses a damaged
folder (``ConfigError``: nothing can be recomputed from it), a sweep recomputes
the grid whose policies are damaged (``saved_problem``). A folder of format 1,
written before checksums, loads unverified.

``load_policy(folder, algo, beta, seed)`` returns the pure ``act(key, obs)``
of one run, sampling pi, or with ``deterministic=True`` its greedy action (the
argmax of the logits, the Gaussian's mean, SAC's squashed mean);
``load_policies(folder, algo)`` all of them with their config and environment
(``ris-jax-evaluate`` evaluates and renders them).

Covered: every learner of ``ris_jax.learners.registry`` (RIS-off-PAC,
RIS-off-PNAC, A3C, PPO, PG, SAC) on any grid, segmented or one call: the
beta sweep, the gap-factor and stable-learning runs, and every program of the
comparison (``policies/<task>_<algo>/``, the tuning programs'
``policies/tune_<task>_<algo>/``). Only the final parameters are kept, not
the best-by-evaluation ones.

A custom environment (``envs.register``) must be registered again in the
process that loads its policy: only its name is saved.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from ris_jax.learners import registry
from ris_jax.learners.config import ConfigError, config_from_dict, config_to_dict
from ris_jax.run import store

__all__ = [
    "POLICY_FORMAT",
    "SavedPolicies",
    "abstract_policies",
    "load_policies",
    "load_policy",
    "load_stacked",
    "policy_folder",
    "save_policies",
]

POLICY_FORMAT = 2
"""Version of the layout of ``policies/<name>/`` (2: with checksums); a folder of another version than 1 or 2 is
refused."""
_FORMATS = (1, POLICY_FORMAT)


def policy_folder(folder: str | Path, name: str) -> Path:
    """``<folder>/policies/<name>``: where the policies of the grid ``name`` are saved."""
    return Path(folder) / "policies" / name


def save_policies(folder: Path, name: str, grid: Any, fingerprint: str, policies: Any) -> Path:
    """Save the stacked ``policies`` (leading axis ``grid.num_runs``) of ``grid`` as ``policies/<name>/``.

    The checkpoint is written first and ``policy.json`` last (atomically), so a
    folder whose ``policy.json`` names this ``fingerprint`` holds a whole
    checkpoint; a save interrupted before that is overwritten by the next one.
    """

    chex.assert_tree_shape_prefix(policies, (grid.num_runs,))
    out = policy_folder(folder, name)
    out.mkdir(parents=True, exist_ok=True)
    (out / "policy.json").unlink(missing_ok=True)
    checkpoint = (out / "final").absolute()
    if checkpoint.exists():
        shutil.rmtree(checkpoint)
    with store.orbax_checkpointer() as checkpointer:
        checkpointer.save(checkpoint, store.non_empty_leaves(jax.tree.map(np.asarray, policies)))
        checkpointer.wait_until_finished()
    config = grid.config
    base_env, env_params = _env_of(config)
    record = {
        "final_checksum": store.folder_checksum(checkpoint),
        "format": POLICY_FORMAT,
        "name": name,
        "fingerprint": fingerprint,
        "config_class": type(config).__name__,
        "config": config_to_dict(config),
        "env": config.env,
        "action_space": type(base_env.action_space(env_params)).__name__,
        "axes": [[axis, list(values)] for axis, values in grid.axes],
        "seeds": list(grid.seed_values),
        "seed_name": grid.seed_name,
        "runs": {
            **{axis: grid.run_values(axis).tolist() for axis, _ in grid.axes},
            grid.seed_name: grid.run_seeds().tolist(),
        },
        "saved": ["final"],
    }
    store.save_json(out / "policy.json", record)
    return out


def _env_of(config: Any):
    from ris_jax import envs

    return envs.make(config.env, **dict(config.env_overrides))


_CONFIG_CLASSES = {entry.config_class.__name__: entry.config_class for entry in registry.REGISTRY}
"""The config classes a ``policy.json`` may name: every registered learner's."""


def _read_record(out: Path) -> dict[str, Any]:
    """``policy.json`` of the folder ``out``, its checksums and that of ``final/`` verified (``store.Damaged``)."""
    record = store.load_json(out / "policy.json")
    if record.get("format") == POLICY_FORMAT and record.get("final_checksum") != store.folder_checksum(out / "final"):
        raise store.Damaged(f"{out.name}/final does not match its checksum")
    return record


def saved_problem(folder: Path, name: str) -> str | None:
    """Why the policies saved as ``policies/<name>`` cannot be used (damaged, unreadable), or None (also: none saved)."""
    out = policy_folder(folder, name)
    if not (out / "policy.json").exists():
        return None
    try:
        _read_record(out)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, store.Damaged) as err:
        return f"its policies are damaged ({err})"
    return None


def load_stacked(folder: Path, name: str, fingerprint: str, abstract: Any) -> Any | None:
    """The stacked policies saved as ``policies/<name>`` under ``fingerprint`` (structure ``abstract``), or None.

    None when nothing is saved there, or (reported by ``store.discard``, folder
    removed) when it belongs to another run or cannot be restored.
    """

    out = policy_folder(folder, name)
    if not (out / "policy.json").exists():
        return None
    try:
        record = _read_record(out)
        if record.get("fingerprint") != fingerprint:
            store.discard(out, "it belongs to another run", f"the policies of {name}")
            return None
        with store.orbax_checkpointer() as checkpointer:
            saved = checkpointer.restore((out / "final").absolute(), store.non_empty_leaves(abstract))
    # Orbax and tensorstore raise many types for a missing or damaged checkpoint.
    except Exception as err:  # noqa: BLE001
        store.discard(out, f"it cannot be restored ({type(err).__name__}: {str(err)[:200]})", f"the policies of {name}")
        return None
    return store.with_empty_leaves(abstract, saved)


def abstract_policies(config: Any, num_runs: int) -> Any:
    """The shapes and dtypes of ``num_runs`` stacked policies of ``config`` (nothing computed)."""
    learner = registry.make_learner(config)
    keys = jax.ShapeDtypeStruct((num_runs, 2), jnp.uint32)
    hyper = registry.hyper(config)  # one run's: a policy's shapes do not depend on its values
    return jax.eval_shape(jax.vmap(lambda k: learner.policy(learner.init(k, hyper))), keys)


class SavedPolicies(NamedTuple):
    """The saved policies of one grid.

    Attributes:
      config: the exact config of the runs (``TrainConfig`` or a baseline's; the traced fields on an axis vary
        per run).
      env: the environment, not auto-resetting; env_params: its params.
      params: the stacked policy pytree, leading axis ``[num_runs]``.
      runs: ``{axis or seed name: [num_runs] values}`` of every run, in grid order.
      act: ``act(policy, key, obs, deterministic=False) -> action`` for ONE observation (``Learner.act``).
      record: the whole ``policy.json``.
    """

    config: Any
    env: Any
    env_params: Any
    params: Any
    runs: dict[str, np.ndarray]
    act: Callable[..., jax.Array]
    record: dict[str, Any]

    def index(self, **selection: float) -> int:
        """The run whose axis values and seed are ``selection`` (every axis with more than one value given).

        Values are compared in float32, as the grid tells runs apart.
        """
        match = np.ones(len(next(iter(self.runs.values()))), bool)
        for key, value in selection.items():
            if key not in self.runs:
                raise ConfigError(
                    f"{key}={value!r}: the saved runs have no axis {key!r}; they have {sorted(self.runs)}"
                )
            column = np.asarray(self.runs[key])
            match &= column == np.asarray(value, column.dtype if key == self.record["seed_name"] else np.float32)
        for key, column in self.runs.items():
            if key not in selection and len(np.unique(column)) > 1:
                raise ConfigError(f"{key} is not given; the saved runs have {key} in {sorted(set(column.tolist()))}")
        if not match.any():
            available = {k: sorted(set(np.asarray(v).tolist())) for k, v in self.runs.items()}
            raise ConfigError(f"no saved run has {selection}; the saved runs have {available}")
        return int(np.flatnonzero(match)[0])

    def policy(self, run: int) -> Any:
        """The policy pytree of run ``run``."""
        return jax.tree.map(lambda leaf: leaf[run], self.params)

    def act_fn(self, run: int, deterministic: bool = False) -> Callable[[chex.PRNGKey, jax.Array], jax.Array]:
        """The pure ``act(key, obs) -> action`` of run ``run``: pi sampled, or with ``deterministic`` its greedy
        action (the key unused)."""
        policy = self.policy(run)
        return lambda key, obs: self.act(policy, key, obs, deterministic)


def load_policies(folder: str | Path, algo: str) -> SavedPolicies:
    """Every saved policy of the grid ``algo`` in ``folder`` (a sweep's output folder); raises ``ConfigError``
    naming the file when nothing usable is saved there."""

    out = policy_folder(folder, algo)
    meta_path = out / "policy.json"
    if not meta_path.exists():
        saved = sorted(p.parent.name for p in (Path(folder) / "policies").glob("*/policy.json"))
        raise ConfigError(f"algo={algo!r}: {meta_path} does not exist; saved policies in {folder}: {saved or 'none'}")
    try:
        record = _read_record(out)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{meta_path} is unreadable ({type(err).__name__}: {err})") from None
    except store.Damaged as err:
        raise ConfigError(
            f"{out}: {err}: the saved policies are damaged and cannot be recomputed from here; "
            "run the sweep that saved them again"
        ) from None
    if record.get("format") not in _FORMATS or record.get("config_class") not in _CONFIG_CLASSES:
        raise ConfigError(
            f"{meta_path} has format {record.get('format')!r} of {record.get('config_class')!r}; "
            f"this version reads formats {list(_FORMATS)} of {sorted(_CONFIG_CLASSES)}"
        )
    config = config_from_dict(_CONFIG_CLASSES[record["config_class"]], record["config"])
    learner = registry.make_learner(config)
    abstract = abstract_policies(config, len(record["runs"][record["seed_name"]]))
    try:
        with store.orbax_checkpointer() as checkpointer:
            saved = checkpointer.restore((out / "final").absolute(), store.non_empty_leaves(abstract))
    # Orbax and tensorstore raise many types for a missing or damaged checkpoint.
    except Exception as err:  # noqa: BLE001
        raise ConfigError(f"{out / 'final'} cannot be restored ({type(err).__name__}: {str(err)[:200]})") from None
    env, env_params = _env_of(config)
    runs = {
        key: np.asarray(values, np.int32 if key == record["seed_name"] else np.float32)
        for key, values in record["runs"].items()
    }
    params = store.with_empty_leaves(abstract, saved)
    return SavedPolicies(config, env, env_params, params, runs, learner.act, record)


def load_policy(
    folder: str | Path,
    algo: str,
    beta: float | None = None,
    seed: int = 0,
    *,
    deterministic: bool = False,
    **axes: float,
) -> Callable[[chex.PRNGKey, jax.Array], jax.Array]:
    """The pure ``act(key, obs [obs_dim]) -> action`` of the saved run ``(algo, beta, seed)`` of ``folder``.

    ``act`` samples pi (clipped to the action box for continuous actions) from the
    run's final parameters, normalising ``obs`` as the run did; with
    ``deterministic`` it takes pi's greedy action instead (the argmax of the
    logits, the Gaussian's mean, SAC's squashed mean; the key unused).
    ``jax.vmap`` it for batches. ``algo`` is the saved grid's name: the learner
    in a sweep, ``<task>_<algo>`` in a comparison. ``axes`` select runs of grids
    over other traced fields (``gap=0.3``, ``step_scale=2``); ``beta`` may be
    left out when the grid has one beta.
    """
    saved = load_policies(folder, algo)
    selection = {**({} if beta is None else {"beta": beta}), saved.record["seed_name"]: seed, **axes}
    return saved.act_fn(saved.index(**selection), deterministic)
