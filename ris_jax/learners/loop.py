"""The one learner contract and the one chunked training loop every learner runs on.

Every learner of the library is a ``Learner``:

- ``init(key, hyper) -> state``: a fresh run (``hyper``: the traced
  hyperparameters, ``ris_jax.learners.config.HyperParams`` for the RIS learners;
  for the baselines, whose other hyperparameters are static, None or a
  ``StepScale``, a traced multiplier of their step sizes, so that a tuning
  grid over step sizes is one ``jax.vmap``-ed program);
- ``run(state, num_chunks, start) -> (state, metrics)``: ``num_chunks`` logging
  chunks, each closed by an evaluation of the policy; ``start`` is the number
  of chunks already run, an unbatched int32 even under ``jax.vmap`` over runs
  (no default: a chunk run again from 0 would reuse chunk 0's keys);
  ``metrics`` have a leading ``[num_chunks]`` axis;
- ``summary(state) -> metrics``: the whole-run records (the last finished
  episodes, the first non-finite update);
- ``evaluate(state, key) -> (returns, lengths)``: the evaluation that closes
  every chunk; ``policy(state)`` (what acting needs, what
  ``ris_jax.run.policy_io`` saves) and ``act(policy, key, obs,
  deterministic=False)`` (the action the environment is given for ONE
  observation: sampled, or with ``deterministic`` the greedy one, the argmax
  of the logits or the mean, SAC's squashed mean); and ``pieces``, the parts of
  its update callable alone (networks, optimizers, losses; the transition
  tests check them).

so that ``train(key, hyper) = run(init(key, hyper), num_logs, 0)`` plus the
summary is the whole run, and a grid (``ris_jax.run.grid``) can stop after any
chunk, save the state and resume with results equal bit for bit to an
uninterrupted run. ``updates_per_chunk`` is what a saved state's ``update``
counter must read after each chunk.

``chunked(...)`` builds this contract, for the RIS learners (``ris_jax.learners.train``)
and the baselines (``ris_jax.learners.baselines``) alike, from a learner's
``update(learner, key, index)``, ``evaluate(learner, key)`` and the parts of
its state whose non-finite entries are counted. ``ris_jax.learners.registry`` maps
each config class to its learner. The loop owns the key
schedule, the episode records, the non-finite records and the chunk
statistics (``ChunkStats``: running reductions, no per-update stack).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any, NamedTuple

import chex
import flax.struct
import jax
import jax.numpy as jnp
import optax

from ris_jax.core.errors import ConfigError
from ris_jax.envs import prng
from ris_jax.learners.episodes import EpisodeTally, FinishedEpisodes, RecentReturns

Metrics = dict[str, jax.Array]


@flax.struct.dataclass
class StepScale:
    """The traced hyperparameter of a baseline: ``step_scale`` multiplies its actor's and critic's step sizes."""

    step_scale: Any

    @classmethod
    def for_runs(
        cls, config: Any, num_runs: int | None = None, values: Mapping[str, Any] | None = None, step_scale: Any = None
    ) -> StepScale | None:
        """The traced input of a baseline's runs: ``step_scale`` (``[num_runs]``), or None (its step sizes as
        configured). A baseline has no traced field, so ``values`` must be empty."""
        if values:
            raise ConfigError(f"{type(config).__name__} has no traced field; got {sorted(values)}")
        return None if step_scale is None else cls(step_scale=step_scale)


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
    """One learner (see the module docstring): ``policy`` and ``act`` (every learner of the library has them)
    are None for a learner whose trained policy cannot be saved; ``pieces`` names the parts of its update."""

    config: Any
    init: Callable[..., Any]
    run: Callable[..., tuple[Any, Metrics]]
    summary: Callable[[Any], Metrics]
    updates_per_chunk: int
    evaluate: Callable[[Any, chex.PRNGKey], tuple[jax.Array, jax.Array]]
    policy: Callable[[Any], Any] | None = None
    act: Callable[..., jax.Array] | None = None
    pieces: Mapping[str, Any] = MappingProxyType({})


def train_of(learner: Learner) -> Callable[..., tuple[Any, Metrics]]:
    """``train(key, hyper=None) -> (state, metrics)``: the whole run, per-chunk and whole-run metrics together."""

    def train(key: chex.PRNGKey, hyper: Any = None):
        state, metrics = learner.run(learner.init(key, hyper), learner.config.num_logs, 0)
        return state, {**metrics, **learner.summary(state)}

    return train


@flax.struct.dataclass
class LoopState:
    """A learner's run between chunks: the learner's own state plus the loop's records.

    Attributes:
      learner: the learner's state (``ris_jax.learners.train.RunState``, a baseline's state).
      recent: the last finished episodes.
      chunk_keys: ``[num_logs, 2]`` the PRNG key of every chunk, drawn at the start.
      update: updates done (the checkpoint check of ``ris_jax.run.store``).
      first_nonfinite: int32, the update (1-based) after which a non-finite value
        was first counted, -1 if never (see ``chunked``).
    """

    learner: Any
    recent: RecentReturns
    chunk_keys: jax.Array
    update: jax.Array
    first_nonfinite: jax.Array

    @property
    def params(self) -> Any:
        """The learner's parameters (the baselines' ``params`` field)."""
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


def _is_summed(name: str) -> bool:
    return name == "nonfinite" or name.endswith("_count")


def _has_max(name: str) -> bool:
    return name.endswith("grad_norm")


@flax.struct.dataclass
class ChunkStats:
    """Running reductions of one chunk's per-update statistics, so that no ``[U]`` stack is kept.

    Per update statistic ``name`` (a scalar): ``nonfinite`` and names ending in
    ``_count`` are summed (``sums``); names ending in ``_max`` keep their
    NaN-ignoring maximum (``maxima``); the rest their NaN-ignoring sum and the
    number of non-NaN values (``sums``, ``counts``), whose ratio is the mean
    (an update that did not learn, e.g. SAC before ``learning_starts``, reports
    NaN); names ending in ``grad_norm`` also keep their maximum, reported as
    ``name + "_max"``. A maximum over no non-NaN value is NaN.
    """

    sums: Metrics
    counts: Metrics
    maxima: Metrics

    @classmethod
    def zeros(cls, stats: Metrics) -> ChunkStats:
        """Empty reductions for statistics shaped like ``stats`` (arrays or ``jax.ShapeDtypeStruct``)."""
        sums = {
            k: jnp.zeros((), v.dtype if _is_summed(k) else jnp.float32)
            for k, v in stats.items()
            if not k.endswith("_max")
        }
        counts = {k: jnp.zeros((), jnp.int32) for k in stats if not _is_summed(k)}
        maxima = {k: jnp.full((), -jnp.inf) for k in stats if k.endswith("_max") or _has_max(k)}
        return cls(sums, counts, maxima)

    def add(self, stats: Metrics) -> ChunkStats:
        """The reductions with one update's ``stats`` folded in."""
        sums, counts, maxima = dict(self.sums), dict(self.counts), dict(self.maxima)
        for name, value in stats.items():
            if _is_summed(name):
                sums[name] = sums[name] + value
                continue
            counts[name] = counts[name] + (~jnp.isnan(value)).astype(jnp.int32)
            if name in maxima:
                maxima[name] = jnp.fmax(maxima[name], value)  # fmax: NaN ignored
            if name in sums:
                sums[name] = sums[name] + jnp.where(jnp.isnan(value), 0.0, value)
        return ChunkStats(sums, counts, maxima)

    def result(self) -> Metrics:
        """One value per statistic (and ``*grad_norm_max``) for the chunk."""
        out = {}
        for name, total in self.sums.items():
            out[name] = total if _is_summed(name) else total / self.counts[name]  # 0 / 0: NaN, no value
        for name, maximum in self.maxima.items():
            out[name if name.endswith("_max") else name + "_max"] = jnp.where(self.counts[name] > 0, maximum, jnp.nan)
        return out


def scaled_init(init_state: Callable[[chex.PRNGKey], tuple[Any, chex.PRNGKey]]) -> Callable[..., tuple[Any, Any]]:
    """A baseline's ``init_state(key)`` as ``chunked`` takes it: ``(key, hyper: StepScale | None)``.

    ``hyper`` None keeps the optimizers' own step sizes (multiplier 1).
    """

    def init(key: chex.PRNGKey, hyper: StepScale | None):
        learner, loop_key = init_state(key)
        return (learner if hyper is None else with_step_scale(learner, hyper.step_scale)), loop_key

    return init


def chunked(
    config: Any,
    init_state: Callable[[chex.PRNGKey, Any], tuple[Any, chex.PRNGKey]],
    update: Callable[[Any, chex.PRNGKey, jax.Array], tuple[Any, FinishedEpisodes, Metrics]],
    evaluate: Callable[[Any, chex.PRNGKey], tuple[jax.Array, jax.Array]],
    learned: Callable[[Any], Any],
    updates_per_chunk: int,
    steps_per_update: int,
    derive: Callable[[Metrics], Metrics] = lambda metrics: metrics,
    *,
    policy: Callable[[Any], Any] | None = None,
    act: Callable[..., jax.Array] | None = None,
    pieces: Mapping[str, Any] | None = None,
) -> Learner:
    """The ``Learner`` of every learner: ``config.num_logs`` chunks of ``updates_per_chunk`` updates.

    Args:
      config: the learner's config (``num_logs``, ``recent_episodes``).
      init_state: ``init_state(key, hyper) -> (learner, loop_key)``: the
        learner's initial state and the key the loop draws its chunk keys from.
      update: ``update(learner, key, index) -> (learner, finished_episodes, stats)``;
        ``index`` is the update's number (0-based), an UNBATCHED int32 even under
        ``vmap`` over seeds, so branching on it stays a real ``lax.cond``;
        ``stats`` is a dict of scalars, one of them the int32 ``nonfinite``,
        reduced over the chunk by ``ChunkStats``.
      evaluate: ``evaluate(learner, key) -> (returns [E], lengths [E])``.
      learned: ``learned(learner) -> pytree``: the parameters AND optimizer
        states, whose non-finite entries are counted at every chunk end (an
        inverse Fisher can hold NaN chunks before the parameters do).
      updates_per_chunk: updates per chunk (static).
      steps_per_update: environment steps of one update, over all envs (static).
      derive: ``derive(chunk_metrics) -> chunk_metrics``: metrics computed from
        the reduced statistics (the RIS learners' variances from first and
        second moments).
      policy: ``policy(learner) -> pytree``, what acting needs (optional).
      act: ``act(policy, key, obs [obs_dim], deterministic=False) -> action`` for ONE observation (optional).
      pieces: the parts of the update callable alone (``Learner.pieces``).

    Keys: chunk ``c``'s key (``chunk_keys[c]``) splits into an update key, split
    into one key per update, and an evaluation key; ``envs.prng.split`` makes
    them (``jax.random.split``'s keys, fused on CPU).

    Per chunk the metrics are ``env_steps``, ``episode_return``,
    ``episode_length``, ``episodes``, ``eval_return``, ``eval_length`` and the
    reduced update ``stats`` (the non-finite entries of ``learned(learner)`` at
    the chunk end added to ``nonfinite``); the summary is ``recent_returns
    [recent_episodes]``, ``recent_lengths``, ``episodes_total`` and
    ``first_nonfinite``: the first update whose ``stats["nonfinite"]`` was
    positive, or the chunk's last update where only the chunk-end count was,
    -1 if neither ever happened.
    """
    num_logs = config.num_logs

    def init(key: chex.PRNGKey, hyper: Any = None) -> LoopState:
        learner, loop_key = init_state(key, hyper)
        return LoopState(
            learner=learner,
            recent=RecentReturns.create(config.recent_episodes),
            chunk_keys=prng.split(loop_key, num_logs),
            update=jnp.zeros((), jnp.int32),
            first_nonfinite=jnp.full((), -1, jnp.int32),
        )

    def first_of(first_nonfinite: jax.Array, nonfinite: jax.Array, update_count: jax.Array) -> jax.Array:
        return jnp.where((first_nonfinite < 0) & (nonfinite > 0), update_count, first_nonfinite)

    def one_update(carry, xs):
        learner, tally, recent, stats_sums, first_nonfinite = carry
        update_key, index = xs
        learner, finished, stats = update(learner, update_key, index)
        tally = tally.add(finished.done, finished.returns, finished.lengths)
        recent = recent.add(finished.done, finished.returns, finished.lengths)
        first_nonfinite = first_of(first_nonfinite, stats["nonfinite"], index + 1)
        return (learner, tally, recent, stats_sums.add(stats), first_nonfinite), None

    def run(state: LoopState, num_chunks: int, start: Any) -> tuple[LoopState, Metrics]:
        def one_chunk(carry, chunk_index):
            learner, recent, first_nonfinite = carry
            update_key, eval_key = prng.split(state.chunk_keys[chunk_index])
            indices = chunk_index * updates_per_chunk + jnp.arange(updates_per_chunk, dtype=jnp.int32)
            update_keys = prng.split(update_key, updates_per_chunk)
            stat_shapes = jax.eval_shape(update, learner, update_keys[0], indices[0])[2]
            (learner, tally, recent, stats_sums, first_nonfinite), _ = jax.lax.scan(
                one_update,
                (learner, EpisodeTally.zeros(), recent, ChunkStats.zeros(stat_shapes), first_nonfinite),
                (update_keys, indices),
            )
            eval_returns, eval_lengths = evaluate(learner, eval_key)
            episode_return, episode_length = tally.means()
            metrics = stats_sums.result()
            metrics["nonfinite"] = metrics["nonfinite"] + count_nonfinite(learned(learner))
            first_nonfinite = first_of(first_nonfinite, metrics["nonfinite"], (chunk_index + 1) * updates_per_chunk)
            metrics = derive(metrics)
            metrics.update(
                episode_return=episode_return,
                episode_length=episode_length,
                episodes=tally.episodes,
                eval_return=jnp.mean(eval_returns),
                eval_length=jnp.mean(eval_lengths.astype(jnp.float32)),
                env_steps=(chunk_index + 1) * (updates_per_chunk * steps_per_update),
            )
            return (learner, recent, first_nonfinite), metrics

        chunks = jnp.asarray(start, jnp.int32) + jnp.arange(num_chunks, dtype=jnp.int32)
        carry = (state.learner, state.recent, state.first_nonfinite)
        (learner, recent, first_nonfinite), metrics = jax.lax.scan(one_chunk, carry, chunks)
        done = state.update + num_chunks * updates_per_chunk
        return state.replace(learner=learner, recent=recent, update=done, first_nonfinite=first_nonfinite), metrics

    def summary(state: LoopState) -> Metrics:
        return {**recent_records(state.recent), "first_nonfinite": state.first_nonfinite}

    return Learner(
        config,
        init,
        run,
        summary,
        updates_per_chunk,
        evaluate=lambda state, key: evaluate(state.learner, key),
        policy=None if policy is None else (lambda state: policy(state.learner)),
        act=act,
        pieces=MappingProxyType(dict(pieces or {})),
    )
