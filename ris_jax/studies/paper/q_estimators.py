"""Off-policy Q estimators on random MDPs (paper section "Empirical Comparison
with Q-Estimators", the set-up of Precup, Sutton & Singh 2000).

100 random MDPs (`envs.random_mdp.generate_mdp`: 100 non-terminal states plus
a terminal, 2 actions, 4 random successors, rewards U[0, 1], termination
probability 0.1 per step so that episodes end), gamma = 1, alpha = 0.001,
target policy pi = (0.8, 0.2) in every state, behaviour "uniform" (0.5, 0.5)
and "different" (0.2, 0.8), 1000 episodes per MDP, each starting in a
uniformly random non-terminal state. Every estimator of
`ris_jax.core.q_estimators` (IS, WIS, PDIS, one-step TD, tree backup, and Q^RIS
for each beta, weight form and RIS mode) learns from the SAME episodes,
starting from Q = 0, with the offline every-visit update at the end of each
episode. After each episode the error is MSE = mean over ALL 200 non-terminal
(s, a) of (Q(s, a) - Q^pi(s, a))^2 with Q^pi from the exact linear solve,
averaged over MDPs; curves are trailing moving averages over 100 episodes
(over the episodes so far for the first 99). "Final MSE" is that average over
the last 100 episodes, with a Student-t 95% CI over MDPs.

Computed in float64 (`jax_enable_x64`): products of IS ratios (up to 4 per
step under the "different" behaviour) overflow float32.

Each behaviour is one compiled program (vmapped over MDPs and over beta,
`lax.scan` over episodes), called in chunks of episodes for progress output.

``QEstimatorConfig`` says what runs (validated at construction); ``run``
computes one behaviour's MSE curves (needs ``jax_enable_x64``), saving its
running state as it goes so that a killed run resumes (``save_path``,
``remove_saves``);
``behaviour_report`` turns them into CSV rows and a markdown section,
``plot`` into a figure, and ``summary_markdown`` adds the set-up
(``experiments/q_estimators.py`` writes them).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ris_jax.core.errors import ConfigError
from ris_jax.core.q_estimators import QTable, update_q
from ris_jax.core.stats import mean_ci95
from ris_jax.envs.random_mdp import exact_q, generate_mdp, sample_episode
from ris_jax.learners import fields
from ris_jax.learners.config import config_to_dict
from ris_jax.run import store
from ris_jax.run.grid import Stopped, wait_interruptibly
from ris_jax.studies import figures
from ris_jax.studies.analysis import markdown_table

PAPER = {"mdps": 100, "states": 100, "episodes": 1000}
BEHAVIOURS = {"uniform": 0.5, "different": 0.2}  # probability of the first action
BASELINES = ("is", "wis", "pdis", "td", "tree_backup")
LABELS = {"is": "IS", "wis": "WIS", "pdis": "PDIS", "td": "one-step TD", "tree_backup": "tree backup"}
PAPER_COMPARED = ("is", "pdis", "td", "tree_backup")  # the estimators the paper plots
WINDOW = 100
# At most one save of the running state per this many seconds (and always at a stop and at the end): saved after
# every chunk, the paper's size (saves of 10-28 MB) spent 2.2-2.4% of the chunks' time in saves (BENCHMARKS.md,
# "Q-estimator saves"); one save per 30 s keeps it below 0.5%, and a kill loses at most 30 s.
SAVE_INTERVAL_S = 30.0

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class QEstimatorConfig:
    """What the experiment computes; validated at construction (``ConfigError`` naming the bad field)."""

    mdps: int = fields.static(PAPER["mdps"], "random MDPs", check=fields.check_positive_int)
    states: int = fields.static(PAPER["states"], "non-terminal states per MDP", check=fields.check_positive_int)
    episodes: int = fields.static(PAPER["episodes"], "episodes per MDP", check=fields.check_positive_int)
    alpha: float = fields.static(0.001, "step size", check=fields.check_non_negative)
    gamma: float = fields.static(1.0, "discount", check=fields.check_unit_interval)
    target: float = fields.static(0.8, "pi(first action)", check=fields.check_unit_interval)
    behaviours: tuple[str, ...] = fields.static(
        tuple(BEHAVIOURS),
        "behaviour policies: uniform (0.5/0.5), different (0.2/0.8)",
        check=fields.names_from(tuple(BEHAVIOURS)),
    )
    betas: tuple[float, ...] = fields.static(
        (0.0, 0.25, 0.5, 0.75, 1.0), "beta values of Q^RIS", check=fields.check_unit_values
    )
    forms: tuple[str, ...] = fields.static(
        ("paper", "exact"), "RIS weight forms", check=fields.names_from(("paper", "exact"))
    )
    ris_modes: tuple[str, ...] = fields.static(
        ("single", "product"),
        "Q^RIS variants (see ris_jax.core.q_estimators)",
        check=fields.names_from(("single", "product")),
    )
    termination_prob: float = fields.static(
        0.1,
        "extra per-step probability of the terminal (envs.random_mdp); > 0 so that episodes end",
        check=fields.check_unit_interval,
    )
    max_len: int = fields.static(
        160, "episode time limit (truncation is counted and reported)", check=fields.check_positive_int
    )
    chunk: int = fields.static(
        100, "episodes per compiled call (progress); must divide episodes", check=fields.check_positive_int
    )
    key_seed: int = fields.static(0, "PRNG seed (MDPs, starts, episodes)", check=fields.check_integer)

    def __post_init__(self):
        fields.check_fields(self)
        if self.termination_prob <= 0:
            raise ConfigError(
                f"termination_prob={self.termination_prob!r} is not allowed; it must be > 0 so that episodes end"
            )
        if self.episodes % self.episodes_per_call:
            raise ConfigError(
                f"chunk={self.chunk!r} is not allowed with episodes={self.episodes}: episodes must be a multiple of it"
            )

    @property
    def episodes_per_call(self) -> int:
        return min(self.chunk, self.episodes)


@dataclasses.dataclass(frozen=True)
class Plan:
    """What one compiled program computes (fields.static)."""

    num_states: int
    max_len: int
    ris_groups: tuple[tuple[str, str], ...]  # (form, mode)
    num_betas: int

    def labels(self, betas) -> list[str]:
        names = [LABELS[b] for b in BASELINES]
        for form, mode in self.ris_groups:
            names += [f"RIS {form} {mode} beta={beta:g}" for beta in betas]
        return names


def _initial_tables(plan: Plan, num_mdps: int):
    """Q = 0 tables for every estimator, [M, S, 2] ([M, B, S, 2] for each RIS group); NumPy, so no compile."""

    def zeros(*batch):
        shape = (num_mdps, *batch, plan.num_states, 2)
        return QTable(values=np.zeros(shape), weight_sum=np.zeros(shape))

    tables = {name: zeros() for name in BASELINES}
    for form, mode in plan.ris_groups:
        tables[f"ris/{form}/{mode}"] = zeros(plan.num_betas)
    return tables


@functools.cache
def _compiled_setup(num_mdps: int, num_states: int, num_episodes: int, termination_prob: float):
    """jit: (seed, pi [S, 2], gamma) -> (MDPs [M], Q^pi [M, S, 2], episode keys [M, E, 2])."""

    def setup(seed, pi, gamma):
        key_mdps, key_episodes = jax.random.split(jax.random.PRNGKey(seed))
        mdps = jax.vmap(lambda k: generate_mdp(k, num_states, 2, 4, termination_prob))(
            jax.random.split(key_mdps, num_mdps)
        )
        q_true = jax.vmap(lambda m: exact_q(m, pi, gamma))(mdps)
        return mdps, q_true, jax.random.split(key_episodes, (num_mdps, num_episodes))

    return jax.jit(setup)


def _policy(num_states: int, first_action_prob: float):
    return np.broadcast_to(np.array([first_action_prob, 1.0 - first_action_prob]), (num_states, 2)).copy()


@functools.cache
def _compiled_chunk(plan: Plan):
    """jit(vmap over MDPs of a scan over episodes).

    (tables, keys [M, E], ...) -> (tables, mse [M, E, K], truncated [M, E], lengths [M, E]).
    """

    def per_mdp(tables, keys, mdp, q_true, pi, b, betas, alpha, gamma):
        def mse(values):
            return jnp.mean((values - q_true) ** 2)

        def one_episode(tables, key):
            key_start, key_episode = jax.random.split(key)
            start = jax.random.randint(key_start, (), 0, plan.num_states)
            episode = sample_episode(key_episode, mdp, b, start, plan.max_len)
            update = functools.partial(
                update_q, episode=episode, target_probs=pi, behaviour_probs=b, alpha=alpha, gamma=gamma
            )
            new, errors = {}, []
            for name in BASELINES:
                new[name] = update(tables[name], estimator=name)
                errors.append(mse(new[name].values)[None])
            for form, mode in plan.ris_groups:
                name = f"ris/{form}/{mode}"
                new[name] = jax.vmap(
                    lambda table, beta: update(table, estimator="ris", beta=beta, form=form, ris_mode=mode)
                )(tables[name], betas)
                errors.append(jax.vmap(mse)(new[name].values))
            return new, (jnp.concatenate(errors), ~episode.terminated, episode.length)

        return jax.lax.scan(one_episode, tables, keys)

    def chunk(tables, keys, mdps, q_true, pi, b, betas, alpha, gamma):
        tables, (errors, truncated, lengths) = jax.vmap(per_mdp, in_axes=(0, 0, 0, 0, None, None, None, None, None))(
            tables, keys, mdps, q_true, pi, b, betas, alpha, gamma
        )
        return tables, errors, truncated, lengths

    return jax.jit(chunk)


class QResult(NamedTuple):
    """One behaviour's outcome (``run``)."""

    errors: np.ndarray  # [M, E, K] MSE per MDP, episode and estimator
    truncated: int  # episodes cut by the time limit, over all MDPs
    labels: list[str]  # the K estimators' names
    mean_q_sq: float  # mean Q^pi^2: the MSE of Q = 0
    mean_length: float  # mean episode length
    seconds: float  # time in the chunks (the first compiles), summed over the sessions of a resumed run


def save_path(out_dir: str | Path, behaviour: str) -> Path:
    """Where ``run`` saves one behaviour's running state (removed by ``remove_saves``)."""
    return Path(out_dir) / f"progress_q_estimators_{behaviour}.npz"


def remove_saves(out_dir: str | Path, config: QEstimatorConfig) -> None:
    """Remove every behaviour's running-state file, once the experiment's final files are written."""
    for behaviour in config.behaviours:
        save_path(out_dir, behaviour).unlink(missing_ok=True)


def _save_fingerprint(config: QEstimatorConfig, behaviour: str) -> str:
    return store.fingerprint_text(
        {"experiment": "q_estimators", "config": config_to_dict(config), "behaviour": behaviour}
    )


def _flat_tables(tables: dict[str, QTable]) -> dict[str, np.ndarray]:
    """The tables as npz entries ``table/<estimator>/<field>``; ``_tables_from`` is the inverse."""
    return {
        f"table/{name}/{field.name}": np.asarray(getattr(table, field.name))
        for name, table in tables.items()
        for field in dataclasses.fields(QTable)
    }


def _tables_from(saved: dict[str, np.ndarray], names) -> dict[str, QTable]:
    return {
        name: QTable(**{field.name: saved[f"table/{name}/{field.name}"] for field in dataclasses.fields(QTable)})
        for name in names
    }


def _save_problem(
    data: dict[str, np.ndarray], config: QEstimatorConfig, tables: dict[str, QTable], num_estimators: int
):
    """Why ``data`` is no running state of this run (``tables``: Q = 0 tables of the right shapes), or None."""
    num_chunks = config.episodes // config.episodes_per_call
    zeros = _flat_tables(tables)
    missing = sorted({"chunks_done", "errors", "truncated", "total_length", "seconds", *zeros} - set(data))
    if missing:
        return f"it lacks {missing}"
    done = int(data["chunks_done"])
    if not 1 <= done <= num_chunks:
        return f"chunks_done={done} is not between 1 and {num_chunks}"
    expected = (config.mdps, done * config.episodes_per_call, num_estimators)
    if data["errors"].shape != expected:
        return f"errors has shape {data['errors'].shape}, expected {expected}"
    for key, zero in zeros.items():
        if data[key].shape != zero.shape:
            return f"{key} has shape {data[key].shape}, expected {zero.shape}"
    return None


def run(
    config: QEstimatorConfig,
    behaviour: str,
    progress: Callable[[str], None] = lambda message: None,
    out_dir: str | Path | None = None,
    should_stop: Callable[[], bool] | None = None,
    save_interval_s: float = SAVE_INTERVAL_S,
) -> QResult:
    """One behaviour's MSE curves and what the report needs (``QResult``).

    The MDPs, Q^pi and the episode keys depend only on the seed, so every
    behaviour (and every estimator) is evaluated on the same MDPs. ``progress``
    gets a line after every compiled call of ``config.episodes_per_call`` episodes.

    With ``out_dir`` (the caller holds ``store.folder_lock(out_dir)``) the running
    state (tables, errors so far, counts) is saved as ``save_path(out_dir,
    behaviour)`` after a chunk once ``save_interval_s`` have passed since the
    last save (0: after every chunk), after the last chunk and at a stop,
    fingerprinted by the config, the behaviour and the code version; a run finds
    it there and resumes after the chunk it holds, with the results of an
    uninterrupted run bit for bit (a chunk's computation depends only on its
    input tables and keys). A damaged or foreign file is reported
    (``store.discard``) and recomputed. ``should_stop()``, asked after every
    chunk but the last, stops the run, once that chunk is saved, by raising
    ``ris_jax.run.grid.Stopped``.
    """
    if not jax.config.read("jax_enable_x64"):
        raise RuntimeError("q_estimators.run needs jax_enable_x64: products of IS ratios overflow float32")
    plan = Plan(
        config.states, config.max_len, tuple((f, m) for f in config.forms for m in config.ris_modes), len(config.betas)
    )
    labels = plan.labels(config.betas)
    pi = _policy(config.states, config.target)
    b = _policy(config.states, BEHAVIOURS[behaviour])
    setup = _compiled_setup(config.mdps, config.states, config.episodes, config.termination_prob)
    mdps, q_true, keys = setup(config.key_seed, pi, config.gamma)
    keys = np.asarray(keys)  # sliced on the host: no compile per slice
    tables = _initial_tables(plan, config.mdps)
    per_call, num_chunks = config.episodes_per_call, config.episodes // config.episodes_per_call
    done, errors, truncated, total_length, seconds = 0, np.zeros((config.mdps, 0, len(labels))), 0, 0, 0.0
    path = None if out_dir is None else save_path(out_dir, behaviour)
    fingerprint = _save_fingerprint(config, behaviour)
    if path is not None:
        check = functools.partial(_save_problem, config=config, tables=tables, num_estimators=len(labels))
        saved = store.load_npz(path, fingerprint, f"q_estimators {behaviour} from the start", check=check)
        if saved is not None:
            done, errors, seconds = int(saved["chunks_done"]), saved["errors"], float(saved["seconds"])
            truncated, total_length = int(saved["truncated"]), int(saved["total_length"])
            tables = _tables_from(saved, tables)
            _log.info("q_estimators %s: resuming after chunk %d of %d", behaviour, done, num_chunks)
    chunk = _compiled_chunk(plan)
    betas = np.asarray(config.betas, np.float64)
    schedule = store.SaveSchedule(save_interval_s)
    for index in range(done, num_chunks):
        start = time.perf_counter()
        first = index * per_call
        outputs = chunk(
            tables, keys[:, first : first + per_call], mdps, q_true, pi, b, betas, config.alpha, config.gamma
        )
        wait_interruptibly(outputs)  # a caller's signal handler runs meanwhile (a second signal stops at once)
        tables, chunk_errors, chunk_truncated, chunk_lengths = jax.tree.map(np.asarray, outputs)
        errors = np.concatenate([errors, chunk_errors], axis=1)
        truncated += int(np.sum(chunk_truncated))
        total_length += int(np.sum(chunk_lengths))
        seconds += time.perf_counter() - start
        progress(f"  {behaviour}: episodes {first + per_call}/{config.episodes} ({seconds:.1f} s)")
        last = index + 1 == num_chunks
        stop = not last and should_stop is not None and should_stop()
        if path is not None and schedule.due(last or stop):
            counts = {"chunks_done": index + 1, "truncated": truncated, "total_length": total_length}
            counts = {name: np.asarray(value) for name, value in {**counts, "seconds": seconds}.items()}
            store.save_result(path, {**_flat_tables(tables), **counts, "errors": errors}, fingerprint)
            schedule.saved()
        if stop:
            raise Stopped(f"behaviour {behaviour}", index + 1, num_chunks)
    if not np.all(np.isfinite(errors)):
        bad = sorted({labels[k] for k in np.nonzero(~np.isfinite(errors))[2]})
        progress(f"  {behaviour}: non-finite MSE (overflow) for {bad}")
    mean_length = total_length / (config.mdps * config.episodes)
    return QResult(errors, truncated, labels, float(np.mean(np.asarray(q_true) ** 2)), mean_length, seconds)


def moving_average(x, window: int = WINDOW):
    """Trailing mean over the last `window` entries of the last axis (fewer at the start)."""
    cumulative = np.cumsum(x, axis=-1)
    shifted = np.concatenate([np.zeros_like(cumulative[..., :window]), cumulative[..., :-window]], axis=-1)
    counts = np.minimum(np.arange(1, x.shape[-1] + 1), window)
    return (cumulative - shifted[..., : x.shape[-1]]) / counts


def plot(curves, labels, behaviour: str, config: QEstimatorConfig, path) -> Path:
    """One panel per Q^RIS group (form, mode): the moving-average MSE of the baselines and of every beta."""
    plt = figures.pyplot()
    groups = [(f, m) for f in config.forms for m in config.ris_modes]
    cols = min(2, len(groups))
    rows = (len(groups) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.2 * cols, 4.2 * rows), squeeze=False)
    episodes = np.arange(1, curves.shape[-1] + 1)
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(config.betas)))
    for ax, (form, mode) in zip(axes.flat, groups):
        for k, name in enumerate(BASELINES):
            ax.plot(episodes, curves[k], color=f"C{k}", ls="--", lw=1.2, label=LABELS[name])
        for j, beta in enumerate(config.betas):
            k = labels.index(f"RIS {form} {mode} beta={beta:g}")
            ax.plot(episodes, curves[k], color=colours[j], lw=1.5, label=f"RIS beta={beta:g}")
        ax.set_yscale("log")
        ax.set_title(f"behaviour {behaviour}: Q^RIS form={form}, mode={mode}", fontsize=10)
        ax.set_xlabel("episode")
        ax.set_ylabel(f"MSE (moving average, {WINDOW} episodes)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, ncol=2)
    for ax in list(axes.flat)[len(groups) :]:
        ax.axis("off")
    fig.tight_layout()
    return figures.save_figure(fig, path)


def verdict(final, labels, behaviour):
    """Markdown lines on the paper's claim "Q^RIS has lower MSE than all but tree backup".

    The claim has two parts, tested per Q^RIS variant with paired 95% CIs of
    the per-MDP final-MSE differences (no multiple-comparison correction):
    (A) Q^RIS is below IS, PDIS and one-step TD; (B) tree backup is below Q^RIS.
    """
    means = final.mean(axis=0)
    index = {name: labels.index(LABELS[name]) for name in BASELINES}
    ris = [k for k, label in enumerate(labels) if label.startswith("RIS")]

    def significantly_below(k, j):
        diff, ci = mean_ci95(final[:, k] - final[:, j])
        return diff + ci < 0

    rivals = ("is", "pdis", "td")
    per_rival = {n: [k for k in ris if significantly_below(k, index[n])] for n in rivals}
    part_a = [k for k in ris if all(k in per_rival[n] for n in rivals)]
    part_a_means = [k for k in ris if all(means[k] < means[index[n]] for n in rivals)]
    part_b = [k for k in ris if significantly_below(index["tree_backup"], k)]
    part_b_means = [k for k in ris if means[index["tree_backup"]] < means[k]]
    both = [k for k in part_a if k in part_b]
    both_means = [k for k in part_a_means if k in part_b_means]
    best = int(np.argmin(means))
    names = lambda ks: ", ".join(labels[k] for k in ks) if ks else "none"  # noqa: E731
    lines = [
        f"- lowest final MSE: {labels[best]} ({means[best]:.4g}).",
        "- baselines: " + ", ".join(f"{LABELS[n]} {means[index[n]]:.4g}" for n in BASELINES) + ".",
        f"- (A) Q^RIS below IS, PDIS and one-step TD: by mean {len(part_a_means)} of {len(ris)} variants; "
        f"significantly {len(part_a)} of {len(ris)} ({names(part_a)}). Significantly below IS: "
        f"{len(per_rival['is'])}, below PDIS: {len(per_rival['pdis'])}, below one-step TD: {len(per_rival['td'])} "
        "(heavy-tailed IS/PDIS errors in a few MDPs widen their CIs).",
        f"- (B) tree backup below Q^RIS: by mean {len(part_b_means)} of {len(ris)} variants; significantly "
        f"{len(part_b)} ({names(part_b)}).",
        f"- **verdict ({behaviour})**: the paper's claim (A and B) "
        + (
            f"HOLDS (significantly) for {len(both)} of {len(ris)} Q^RIS variants: {names(both)}."
            if both
            else f"does NOT hold significantly for any of the {len(ris)} Q^RIS variants"
        )
        + (
            f"; by means alone it holds for {len(both_means)} ({names(both_means)})."
            if both_means and not both
            else ""
            if both
            else "; nor by means alone."
        ),
    ]
    wis = index["wis"]
    lines.append(
        f"- WIS (not in the paper's figure): {means[wis]:.4g}; Q^RIS variants below it: "
        f"{sum(means[k] < means[wis] for k in ris)} of {len(ris)}."
    )
    return lines


def behaviour_report(config: QEstimatorConfig, behaviour: str, result: QResult) -> dict[str, Any]:
    """One behaviour's outputs from ``run``'s ``result``: CSV rows (``curves``, ``final``, ``per_mdp``), the
    moving-average curves ``mean_curve`` [K, E] with their ``labels``, and its markdown ``section``."""
    errors, truncated, labels, mean_q_sq, mean_length, seconds = result
    visits = config.episodes * mean_length / (config.states * 2)
    mean_curve = moving_average(errors.mean(axis=0).T)  # [K, E]
    final = errors[:, -min(WINDOW, config.episodes) :, :].mean(axis=1)  # [M, K]
    per_mdp_rows = [
        {"behaviour": behaviour, "mdp": m, "estimator": label, "final_mse": float(final[m, k])}
        for m in range(final.shape[0])
        for k, label in enumerate(labels)
    ]
    curve_rows = [
        {
            "behaviour": behaviour,
            "estimator": label,
            "episode": e + 1,
            "mse_moving_average": float(mean_curve[k, e]),
            "mse": float(errors[:, e, k].mean()),
        }
        for k, label in enumerate(labels)
        for e in range(config.episodes)
    ]
    if config.mdps >= 2:
        means, cis = mean_ci95(final, axis=0)
    else:
        means, cis = final[0], np.full(len(labels), np.nan)
    ranks = np.argsort(np.argsort(means)) + 1
    floor = (1.0 - config.alpha) ** (2 * visits) * mean_q_sq
    median_final = float(np.median([means[k] for k, label in enumerate(labels) if label != "WIS"]))
    final_rows = [
        {
            "behaviour": behaviour,
            "estimator": label,
            "final_mse": float(means[k]),
            "ci95": float(cis[k]),
            "rank": int(ranks[k]),
        }
        for k, label in enumerate(labels)
    ]
    table = markdown_table(
        ["rank", "estimator", "final MSE", "95% CI"],
        [(int(ranks[k]), labels[k], float(means[k]), float(cis[k])) for k in np.argsort(means)],
    )
    lines = verdict(final, labels, behaviour) if config.mdps >= 2 else ["- (one MDP: no CI, no verdict)"]
    section = (
        f"## Behaviour {behaviour} (b = {BEHAVIOURS[behaviour]}/{1 - BEHAVIOURS[behaviour]:.1f})\n\n"
        f"Initial MSE (Q = 0) = mean Q^pi^2 = {mean_q_sq:.4g}; truncated episodes: {truncated} of "
        f"{config.mdps * config.episodes}; mean episode length {mean_length:.2f}; {seconds:.1f} s. "
        f"Each (s, a) is updated about {visits:.3g} times in {config.episodes} episodes; even a noise-free "
        f"constant-alpha average would keep an MSE of about (1 - alpha)^(2 x {visits:.3g}) x {mean_q_sq:.4g} "
        f"= {floor:.4g} from the Q = 0 start (WIS, whose step is w / sum of weights, is exempt): "
        + (
            f"the other final MSEs (median {median_final:.4g}) mostly measure how fast each estimator "
            "forgets Q = 0, not its variance."
            if floor >= 0.5 * median_final
            else f"the start is largely forgotten (median final MSE {median_final:.4g}), so the differences "
            "reflect variance and bias."
        )
        + "\n\n"
        + "\n".join(lines)
        + "\n\n"
        + table
    )
    return {
        "curves": curve_rows,
        "final": final_rows,
        "per_mdp": per_mdp_rows,
        "mean_curve": mean_curve,
        "labels": labels,
        "section": section,
    }


def summary_markdown(config: QEstimatorConfig, sections: list[str], elapsed: float) -> str:
    """``summary.md``: the set-up, then each behaviour's section (``behaviour_report``)."""
    header = (
        '# Off-policy Q estimators on random MDPs (paper section "Empirical Comparison with Q-Estimators")\n\n'
        f"{config.mdps} MDPs x {config.states} non-terminal states, 2 actions, 4 successors, termination "
        f"probability {config.termination_prob}, time limit {config.max_len}; gamma = {config.gamma}, "
        f"alpha = {config.alpha}, pi = {config.target}/{1 - config.target:.1f}; {config.episodes} episodes per MDP "
        "from uniform random start states; Q = 0 initially; offline every-visit updates. MSE over all non-terminal "
        "(s, a) against exact Q^pi, averaged over MDPs; final MSE = mean of the last "
        f"{min(WINDOW, config.episodes)} episodes, 95% CI over MDPs. Q^RIS: betas {list(config.betas)}, forms "
        f"{list(config.forms)}, modes {list(config.ris_modes)} (definitions in ris_jax/core/q_estimators.py). "
        f"Seed {config.key_seed}. Wall time {elapsed:.1f} s.\n\n"
    )
    return header + "\n".join(sections)
