"""The one learner contract and the chunked training loop of the baselines.

Every learner of the library is a ``Learner``:

- ``init(key, hyper) -> state``: a fresh run (``hyper``: the traced
  hyperparameters, ``ris_jax.config.HyperParams`` for the RIS learners;
  for the baselines, whose other hyperparameters are static, None or a
  ``StepScale``, a traced multiplier of their step sizes, so that a tuning
  grid over step sizes is one ``jax.vmap``-ed program);
- ``run(state, num_chunks, start) -> (state, metrics)``: ``num_chunks`` logging
  chunks, each closed by an evaluation of the policy; ``start`` is the number
  of chunks already run, an unbatched int32 even under ``jax.vmap`` over runs;
  ``metrics`` have a leading ``[num_chunks]`` axis;
- ``summary(state) -> metrics``: the whole-run records (the last finished
  episodes, non-finite markers).

so that ``train(key, hyper) = run(init(key, hyper), num_logs, 0)`` plus the
summary is the whole run, and a grid (``ris_jax.grid``) can stop after any
chunk, save the state and resume with results equal bit for bit to an
uninterrupted run. ``updates_per_chunk`` is what a saved state's ``update``
counter must read after each chunk.

``chunked(...)`` builds this contract for the baselines from their
``update(learner, key, index)`` and ``evaluate(learner, key)``; the RIS
learners build theirs in ``ris_jax.train``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp
import optax

from ris_jax.episodes import EpisodeTally, RecentReturns
from ris_jax.errors import ConfigError

Metrics = dict[str, jax.Array]


@flax.struct.dataclass
class StepScale:
    """The traced hyperparameter of a baseline: ``step_scale`` multiplies its actor's and critic's step sizes."""

    step_scale: Any


class StepScaledState(NamedTuple):
    """State of ``step_scaled``: the wrapped optimizer's state and the multiplier (float32 scalar)."""

    inner: Any
    step_scale: jax.Array


def step_scaled(optimizer: optax.GradientTransformation) -> optax.GradientTransformation:
    """``optimizer`` with its updates multiplied by a traced ``step_scale`` held in its state (1 at ``init``).

    For Adam, RMSprop and SGD (after gradient clipping) the update is linear in
    the learning rate, so a multiplier ``s`` is the step size ``s * lr``
    exactly; holding it in the state lets one compiled program run several step
    sizes (``with_step_scale``). At 1 the updates are unchanged bit for bit
    (``u * 1 = u`` in floating point).
    """

    def init(params):
        return StepScaledState(optimizer.init(params), jnp.ones((), jnp.float32))

    def update(updates, state, params=None):
        updates, inner = optimizer.update(updates, state.inner, params)
        return jax.tree.map(lambda u: u * state.step_scale, updates), StepScaledState(inner, state.step_scale)

    return optax.GradientTransformation(init, update)


def with_step_scale(tree: Any, step_scale: Any) -> Any:
    """``tree`` with every ``StepScaledState`` in it set to ``step_scale``; ConfigError if it holds none."""
    is_scaled = lambda node: isinstance(node, StepScaledState)  # noqa: E731
    found = [node for node in jax.tree.leaves(tree, is_leaf=is_scaled) if is_scaled(node)]
    if not found:
        raise ConfigError("step_scale given, but this learner has no step-scaled optimizer")
    value = jnp.asarray(step_scale, jnp.float32)
    return jax.tree.map(
        lambda node: node._replace(step_scale=value) if is_scaled(node) else node, tree, is_leaf=is_scaled
    )


class Learner(NamedTuple):
    """``init``, ``run`` and ``summary`` of one learner (see the module docstring)."""

    config: Any
    init: Callable[..., Any]
    run: Callable[..., tuple[Any, Metrics]]
    summary: Callable[[Any], Metrics]
    updates_per_chunk: int


def train_of(learner: Learner) -> Callable[..., tuple[Any, Metrics]]:
    """``train(key, hyper=None) -> (state, metrics)``: the whole run, per-chunk and whole-run metrics together."""

    def train(key: chex.PRNGKey, hyper: Any = None):
        state, metrics = learner.run(learner.init(key, hyper), learner.config.num_logs, 0)
        return state, {**metrics, **learner.summary(state)}

    return train


@flax.struct.dataclass
class LoopState:
    """A baseline's run between chunks: the learner's own state plus the loop's records.

    Attributes:
      learner: the baseline's state (a pytree with a ``params`` field).
      recent: the last finished episodes.
      chunk_keys: ``[num_logs, 2]`` the PRNG key of every chunk, drawn at the start.
      update: updates done (the checkpoint check of ``ris_jax.store``).
    """

    learner: Any
    recent: RecentReturns
    chunk_keys: jax.Array
    update: jax.Array

    @property
    def params(self) -> Any:
        """The learner's parameters."""
        return self.learner.params


def recent_records(recent: RecentReturns) -> Metrics:
    """The whole-run record of the last finished episodes, oldest first: ``recent_returns``,
    ``recent_lengths`` (``[recent_episodes]``, NaN / 0 padding first) and ``episodes_total``."""
    recent_returns, recent_lengths = recent.chronological()
    return {"recent_returns": recent_returns, "recent_lengths": recent_lengths, "episodes_total": recent.count}


def count_nonfinite(*trees: Any) -> jax.Array:
    """Number of NaN/inf entries in all leaves of ``trees`` (int32 scalar)."""
    leaves = jax.tree.leaves(trees)
    return sum((jnp.sum(~jnp.isfinite(x), dtype=jnp.int32) for x in leaves), jnp.zeros((), jnp.int32))


def _reduce_chunk(stats: Metrics) -> Metrics:
    """Per-update ``[U]`` statistics to one value per chunk.

    ``nonfinite`` and names ending in ``_count`` are summed; the rest are averaged
    ignoring NaN (an update that did not learn, e.g. SAC before
    ``learning_starts``, reports NaN); gradient norms also get their maximum.
    """
    out = {}
    for name, values in stats.items():
        if name == "nonfinite" or name.endswith("_count"):
            out[name] = jnp.sum(values)
        else:
            out[name] = jnp.nanmean(values)
            if name.endswith("grad_norm"):
                out[name + "_max"] = jnp.nanmax(values)
    return out


def chunked(
    config: Any,
    init_state: Callable[[chex.PRNGKey], tuple[Any, chex.PRNGKey]],
    update: Callable[[Any, chex.PRNGKey, jax.Array], tuple[Any, Any, Metrics]],
    evaluate: Callable[[Any, chex.PRNGKey], tuple[jax.Array, jax.Array]],
    steps_per_update: int,
) -> Learner:
    """The ``Learner`` of a baseline: ``config.num_logs`` chunks of ``config.updates_per_chunk`` updates.

    Args:
      config: the baseline's config (``num_logs``, ``updates_per_chunk``, ``recent_episodes``).
      init_state: ``init_state(key) -> (learner, loop_key)``: the learner's initial
        state (a pytree with a ``params`` field, whose non-finite entries are
        counted at every chunk end) and the key the loop draws its chunk keys from.
      update: ``update(learner, key, index) -> (learner, finished_episodes, stats)``;
        ``index`` is the update's number (0-based), an UNBATCHED int32 even under
        ``vmap`` over seeds, so branching on it stays a real ``lax.cond``;
        ``stats`` is a dict of scalars, one of them ``nonfinite``.
      evaluate: ``evaluate(learner, key) -> (returns [E], lengths [E])``.
      steps_per_update: environment steps of one update, over all envs (static).

    Per chunk the metrics are ``env_steps``, ``episode_return``,
    ``episode_length``, ``episodes``, ``eval_return``, ``eval_length`` and the
    update ``stats`` reduced by ``_reduce_chunk`` (the non-finite entries of
    ``learner.params`` at the chunk end added to ``nonfinite``); the summary is
    ``recent_returns [recent_episodes]``, ``recent_lengths``, ``episodes_total``.
    """
    num_logs, updates_per_chunk = config.num_logs, config.updates_per_chunk

    def init(key: chex.PRNGKey, hyper: StepScale | None = None) -> LoopState:
        learner, loop_key = init_state(key)
        if hyper is not None:  # None: the optimizers' own step sizes (multiplier 1)
            learner = with_step_scale(learner, hyper.step_scale)
        return LoopState(
            learner=learner,
            recent=RecentReturns.create(config.recent_episodes),
            chunk_keys=jax.random.split(loop_key, num_logs),
            update=jnp.zeros((), jnp.int32),
        )

    def one_update(carry, xs):
        learner, tally, recent = carry
        update_key, index = xs
        learner, finished, stats = update(learner, update_key, index)
        tally = tally.add(finished.done, finished.returns, finished.lengths)
        recent = recent.add(finished.done, finished.returns, finished.lengths)
        return (learner, tally, recent), stats

    def run(state: LoopState, num_chunks: int, start: Any = 0) -> tuple[LoopState, Metrics]:
        def one_chunk(carry, chunk_index):
            learner, recent = carry
            update_key, eval_key = jax.random.split(state.chunk_keys[chunk_index])
            indices = chunk_index * updates_per_chunk + jnp.arange(updates_per_chunk, dtype=jnp.int32)
            (learner, tally, recent), stats = jax.lax.scan(
                one_update,
                (learner, EpisodeTally.zeros(), recent),
                (jax.random.split(update_key, updates_per_chunk), indices),
            )
            eval_returns, eval_lengths = evaluate(learner, eval_key)
            episode_return, episode_length = tally.means()
            metrics = _reduce_chunk(stats)
            metrics["nonfinite"] = metrics["nonfinite"] + count_nonfinite(learner.params)
            metrics.update(
                episode_return=episode_return,
                episode_length=episode_length,
                episodes=tally.episodes,
                eval_return=jnp.mean(eval_returns),
                eval_length=jnp.mean(eval_lengths.astype(jnp.float32)),
                env_steps=(chunk_index + 1) * (updates_per_chunk * steps_per_update),
            )
            return (learner, recent), metrics

        chunks = jnp.asarray(start, jnp.int32) + jnp.arange(num_chunks, dtype=jnp.int32)
        (learner, recent), metrics = jax.lax.scan(one_chunk, (state.learner, state.recent), chunks)
        done = state.update + num_chunks * updates_per_chunk
        return state.replace(learner=learner, recent=recent, update=done), metrics

    def summary(state: LoopState) -> Metrics:
        return recent_records(state.recent)

    return Learner(config, init, run, summary, updates_per_chunk)
