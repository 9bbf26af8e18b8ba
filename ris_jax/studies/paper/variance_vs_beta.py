"""Variance of the RIS weight and of the RIS estimate of E_pi[R] versus beta,
beside the closed form of the paper's Theorem 1 (section "Variance versus Beta").

The paper: gamma = 0.99, 5 actions, random target and behaviour policies,
1000 simulations per beta, "the mean variance for each beta". It does not say
what is sampled inside a simulation, so here, precisely:

  simulation i: logits of pi and of b ~ N(0, logit_scale^2) over the 5 actions
    (softmax), rewards R(a) ~ U[0, 1] (one per action, fixed in the
    simulation), and n = `samples` actions A_1..A_n ~ b. The same draws serve
    every beta and both weight forms (common random numbers).
  weight variance: the sample variance (ddof = 1) over j of mu_beta(A_j).
  estimate variance: the sample variance over j of mu_beta(A_j) R(A_j), the
    variance of the one-sample RIS estimate of E_pi[R] (an n-sample average
    has 1/n of it); its exact value sum_a b(a) (mu_a R_a)^2 - (sum_a b(a) mu_a R_a)^2
    is reported too, with the bias sum_a b(a) mu_a R_a - sum_a pi(a) R_a.
  Theorem 1: V = 2 gamma (1 - gamma) (1 - beta) / [beta pi(A) + (1 - beta) b(A)]^2,
    averaged over the same A_j.
Each quantity is averaged over the simulations ("mean variance"), with a
Student-t 95% CI. mu_beta is `ris_weight` with form "paper" (eq. 4) and
"exact" (Yamada et al.); ordinary IS (pi/b) is the beta-independent
reference. One jitted program, vmapped over the simulations and over a block
of ``betas_per_call`` betas, is called once per block of betas.

``VarianceConfig`` says what runs (validated at construction); ``simulate``
runs it, saving the finished blocks as it goes so that a stopped or killed run
resumes (``save_path``, ``remove_saves``); ``summarise``, ``findings``, ``plot`` and ``summary_markdown`` turn the
per-simulation statistics into the CSV rows, the verdict, the figure and
``summary.md`` (``experiments/variance_vs_beta.py`` writes them).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ris_jax.core.errors import ConfigError
from ris_jax.core.stats import mean_ci95
from ris_jax.core.weights import is_weight, ris_weight
from ris_jax.learners import fields
from ris_jax.learners.config import config_to_dict
from ris_jax.run import store
from ris_jax.run.grid import Stopped, wait_interruptibly
from ris_jax.studies import figures
from ris_jax.studies.analysis import markdown_rows

NUM_ACTIONS = 5
PAPER_SIMS = 1000
DEFAULT_BETAS = tuple(round(0.05 * i, 2) for i in range(21))
ESTIMATORS = ("ris-paper", "ris-exact", "is")
STATISTICS = ("weight_var", "estimate_var", "exact_estimate_var", "bias", "exact_second_moment")
"""What ``simulate`` measures per estimator: its keys are ``<estimator>/<statistic>``, and ``theorem1``."""
# The summary's table: (header, key of the CSV row).
TABLE_COLUMNS = (
    "estimator",
    "beta",
    ("weight var", "mean_weight_var"),
    ("estimate var (sampled)", "mean_estimate_var"),
    ("estimate var (exact)", "mean_exact_estimate_var"),
    ("bias", "mean_bias"),
    ("Theorem 1", "mean_theorem1"),
)
# At most one save of the finished blocks per this many seconds (and always at a stop and after the last block): a
# kill loses at most 30 s, and a save (at most a few MB at the paper's size) is rare next to the blocks' time.
SAVE_INTERVAL_S = 30.0

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class VarianceConfig:
    """What the experiment computes; validated at construction (``ConfigError`` naming the bad field)."""

    seeds: int = fields.static(PAPER_SIMS, "simulations (seeds) per beta", check=fields.check_positive_int)
    samples: int = fields.static(1000, "actions A ~ b drawn in each simulation (>= 2)", check=fields.check_positive_int)
    betas: tuple[float, ...] = fields.static(
        DEFAULT_BETAS, "beta values in [0, 1], each once", check=fields.check_unit_values
    )
    gamma: float = fields.static(0.99, "discount in Theorem 1", check=fields.check_unit_interval)
    logit_scale: float = fields.static(
        1.0, "standard deviation of the random policy logits", check=fields.check_non_negative
    )
    key_seed: int = fields.static(0, "PRNG seed of the simulations", check=fields.check_integer)
    betas_per_call: int = fields.static(
        7,
        "betas per compiled call, the unit a stopped run resumes from (the last call is padded); the bits of a result "
        "depend on it, and 7 gives those of docs/results/variance_vs_beta/",
        check=fields.check_positive_int,
    )

    def __post_init__(self):
        fields.check_fields(self)
        if self.samples < 2:
            raise ConfigError(f"samples={self.samples!r} is not allowed; it must be >= 2 for a sample variance")
        # Rows, figures and verdicts run along increasing beta, whatever order the betas were given in.
        object.__setattr__(self, "betas", tuple(sorted(self.betas)))

    @property
    def block_size(self) -> int:
        """Betas per call: ``betas_per_call``, or every beta when there are fewer."""
        return min(self.betas_per_call, len(self.betas))

    @property
    def num_blocks(self) -> int:
        return -(-len(self.betas) // self.block_size)


@functools.cache
def _compiled_block(num_samples: int, gamma: float, logit_scale: float):
    """jit: (simulation keys [N, 2], betas [C]) -> ``{<estimator>/<statistic>: [C, N], "theorem1": [C, N]}``.

    Simulation i draws from key i alone, the same draws at every beta (common random numbers).
    """

    def one_simulation(sim_key, beta):
        k_pi, k_b, k_r, k_a = jax.random.split(sim_key, 4)
        log_pi = jax.nn.log_softmax(logit_scale * jax.random.normal(k_pi, (NUM_ACTIONS,)))
        log_b = jax.nn.log_softmax(logit_scale * jax.random.normal(k_b, (NUM_ACTIONS,)))
        rewards = jax.random.uniform(k_r, (NUM_ACTIONS,))
        actions = jax.random.categorical(k_a, log_b, shape=(num_samples,))
        b_all, pi_all = jnp.exp(log_b), jnp.exp(log_pi)
        target_value = jnp.sum(pi_all * rewards)

        def statistics(weight_per_action):
            weights = weight_per_action[actions]
            terms = weights * rewards[actions]
            mean_term = jnp.sum(b_all * weight_per_action * rewards)
            return {
                "weight_var": jnp.var(weights, ddof=1),
                "estimate_var": jnp.var(terms, ddof=1),
                "exact_estimate_var": jnp.sum(b_all * (weight_per_action * rewards) ** 2) - mean_term**2,
                "bias": mean_term - target_value,
                # E_b[(mu R)^2], what the paper's Theorem 2 gives as the variance at beta = 0.
                "exact_second_moment": jnp.sum(b_all * (weight_per_action * rewards) ** 2),
            }

        out = {}
        for form in ("paper", "exact"):
            for name, value in statistics(ris_weight(log_pi, log_b, beta, form)).items():
                out[f"ris-{form}/{name}"] = value
        for name, value in statistics(is_weight(log_pi, log_b)).items():
            out[f"is/{name}"] = value
        mixture = beta * pi_all[actions] + (1.0 - beta) * b_all[actions]
        out["theorem1"] = jnp.mean(2.0 * gamma * (1.0 - gamma) * (1.0 - beta) / mixture**2)
        return out

    return jax.jit(lambda keys, betas: jax.vmap(lambda beta: jax.vmap(lambda k: one_simulation(k, beta))(keys))(betas))


def save_path(out_dir: str | Path) -> Path:
    """Where ``simulate`` saves the finished blocks (removed by ``remove_saves``)."""
    return Path(out_dir) / "progress_variance_vs_beta.npz"


def remove_saves(out_dir: str | Path) -> None:
    """Remove the saved blocks, once the experiment's final files are written."""
    save_path(out_dir).unlink(missing_ok=True)


def _names() -> list[str]:
    """The keys of ``simulate``'s statistics, in the order the compiled program returns them (sorted)."""
    return sorted([f"{est}/{name}" for est in ESTIMATORS for name in STATISTICS] + ["theorem1"])


def _save_problem(data: dict[str, np.ndarray], config: VarianceConfig) -> str | None:
    """Why ``data`` is no save of the finished blocks of ``config``'s run, or None."""
    missing = sorted({"blocks_done", *_names()} - set(data))
    if missing:
        return f"it lacks {missing}"
    done = int(data["blocks_done"])
    if not 1 <= done <= config.num_blocks:
        return f"blocks_done={done} is not between 1 and {config.num_blocks}"
    expected = (min(done * config.block_size, len(config.betas)), config.seeds)
    for name in _names():
        if data[name].shape != expected:
            return f"{name} has shape {data[name].shape}, expected {expected}"
    return None


def simulate(
    config: VarianceConfig,
    progress: Callable[[str], None] = lambda message: None,
    out_dir: str | Path | None = None,
    should_stop: Callable[[], bool] | None = None,
    save_interval_s: float = SAVE_INTERVAL_S,
) -> dict[str, np.ndarray]:
    """All simulations for all betas, one compiled call per block of ``config.block_size`` betas.

    Returns a dict of arrays: for each estimator in ESTIMATORS, "<est>/weight_var",
    "<est>/estimate_var", "<est>/exact_estimate_var", "<est>/bias" and
    "<est>/exact_second_moment" of shape [B, N] ([1, N] for "is"; B betas, N
    simulations), and "theorem1" [B, N]. ``progress`` gets a line after every block.

    Every call has the same shape (the last block is padded with its last beta,
    whose rows are dropped), so the program compiles once, and a beta's numbers do
    not depend on which block computed it. With ``out_dir`` (the caller holds
    ``store.folder_lock(out_dir)``) the finished blocks are saved as
    ``save_path(out_dir)`` after a block once ``save_interval_s`` have passed since
    the last save (0: after every block), after the last block and at a stop,
    fingerprinted by the config and the code version; a run finds them there and
    resumes after the last saved block, with the arrays of an uninterrupted run bit
    for bit. A damaged or foreign file is reported (``store.discard``) and
    recomputed. ``should_stop()``, asked after every block but the last, stops the
    run, once that block is saved, by raising ``ris_jax.run.grid.Stopped`` (unit "block").
    """
    size, num_blocks, num_betas = config.block_size, config.num_blocks, len(config.betas)
    betas = np.asarray(config.betas, np.float32)
    padded = np.concatenate([betas, np.full(num_blocks * size - num_betas, betas[-1], np.float32)])
    sim_keys = jax.random.split(jax.random.PRNGKey(config.key_seed), config.seeds)
    program = _compiled_block(config.samples, config.gamma, config.logit_scale)
    done, results = 0, {name: np.zeros((0, config.seeds), np.float32) for name in _names()}
    path = None if out_dir is None else save_path(out_dir)
    fingerprint = store.fingerprint_text({"experiment": "variance_vs_beta", "config": config_to_dict(config)})
    if path is not None:
        check = functools.partial(_save_problem, config=config)
        saved = store.load_npz(path, fingerprint, "variance_vs_beta from the start", check=check)
        if saved is not None:
            done = int(saved.pop("blocks_done"))
            results = {name: saved[name] for name in _names()}
            _log.info("variance_vs_beta: resuming after block %d of %d", done, num_blocks)
    schedule = store.SaveSchedule(save_interval_s)
    for index in range(done, num_blocks):
        outputs = program(sim_keys, padded[index * size : (index + 1) * size])
        wait_interruptibly(outputs)  # a caller's signal handler runs meanwhile (a second signal stops at once)
        kept = min(size, num_betas - index * size)
        results = {name: np.concatenate([results[name], np.asarray(outputs[name])[:kept]]) for name in results}
        progress(f"  betas {min((index + 1) * size, num_betas)}/{num_betas}")
        last = index + 1 == num_blocks
        stop = not last and should_stop is not None and should_stop()
        if path is not None and schedule.due(last or stop):
            store.save_result(path, {**results, "blocks_done": np.asarray(index + 1)}, fingerprint)
            schedule.saved()
        if stop:
            raise Stopped("variance_vs_beta", index + 1, num_blocks, unit="block")
    # IS does not depend on beta: keep one row.
    return {k: (v[:1] if k.startswith("is/") else v) for k, v in results.items()}


def summarise(results: dict[str, np.ndarray], betas) -> list[dict[str, Any]]:
    """CSV rows: one per (estimator, beta), means and 95% CI half-widths over simulations."""
    rows = []
    theorem_mean, theorem_ci = mean_ci95(results["theorem1"], axis=1)
    for est in ESTIMATORS:
        est_betas = [None] if est == "is" else betas
        for i, beta in enumerate(est_betas):
            row = {"estimator": est, "beta": "" if beta is None else beta}
            for name in ("weight_var", "estimate_var", "exact_estimate_var", "exact_second_moment", "bias"):
                mean, ci = mean_ci95(results[f"{est}/{name}"][i])
                row[f"mean_{name}"], row[f"ci95_{name}"] = float(mean), float(ci)
            row["mean_theorem1"] = "" if beta is None else float(theorem_mean[i])
            row["ci95_theorem1"] = "" if beta is None else float(theorem_ci[i])
            rows.append(row)
    return rows


def _series(rows, est, key):
    return np.array([r[key] for r in rows if r["estimator"] == est], float)


def plot(rows, betas, path) -> Path:
    """Weight and estimate variance against beta, measured and Theorem 1's closed form."""
    plt = figures.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    theorem = _series(rows, "ris-paper", "mean_theorem1")
    for ax, key, title in (
        (axes[0], "weight_var", "variance of the weight mu_beta(A), A ~ b"),
        (axes[1], "estimate_var", "variance of the one-sample estimate mu_beta(A) R(A)"),
    ):
        for est, style in (("ris-paper", "o-"), ("ris-exact", "s-")):
            mean = _series(rows, est, f"mean_{key}")
            ci = _series(rows, est, f"ci95_{key}")
            ax.plot(betas, mean, style, ms=3, label=f"measured, {est}")
            ax.fill_between(betas, mean - ci, mean + ci, alpha=0.2)
        is_mean = _series(rows, "is", f"mean_{key}")[0]
        ax.axhline(is_mean, color="grey", ls="--", label="measured, ordinary IS")
        ax.plot(betas, theorem, "k^:", ms=3, label="Theorem 1 closed form")
        ax.set_yscale("symlog", linthresh=1e-3)
        ax.set_xlabel("beta")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean over simulations")
    axes[1].legend(fontsize=8)
    return figures.save_figure(fig, path)


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def findings(rows, betas) -> str:
    """The markdown verdict, computed from the numbers in `rows`."""
    betas = np.asarray(betas, float)
    theorem = _series(rows, "ris-paper", "mean_theorem1")
    lines = []
    interior = betas < 1.0
    for est in ("ris-paper", "ris-exact"):
        wv = _series(rows, est, "mean_weight_var")
        ev = _series(rows, est, "mean_estimate_var")
        ev_ci = _series(rows, est, "ci95_estimate_var")
        lines.append(f"**{est}**")
        if betas[-1] == 1.0:
            lines.append(
                f"- beta = 1: Theorem 1 gives {_fmt(theorem[-1])}; measured weight variance "
                f"{_fmt(wv[-1])} ({'agrees: the weight is 1' if wv[-1] < 1e-8 else 'does not agree'}); "
                f"measured estimate variance {_fmt(ev[-1])} "
                f"({'agrees' if ev[-1] < 1e-8 else 'does NOT agree: mu = 1 leaves Var_b(R), not 0'})."
            )
        if interior.any():
            ratio = theorem[interior] / ev[interior]
            lines.append(
                f"- magnitude for beta < 1: Theorem 1 / measured estimate variance ranges over "
                f"[{_fmt(ratio.min())}, {_fmt(ratio.max())}] "
                f"({'within a factor 2 everywhere' if np.all((ratio > 0.5) & (ratio < 2)) else 'not within a factor 2'}); "
                f"Theorem 1 / measured weight variance over "
                f"[{_fmt((theorem[interior] / wv[interior]).min())}, {_fmt((theorem[interior] / wv[interior]).max())}]."
            )
        for name, values, _ci in (("weight", wv, _series(rows, est, "ci95_weight_var")), ("estimate", ev, ev_ci)):
            rises = [
                f"{betas[i]:g}->{betas[i + 1]:g} (+{_fmt(values[i + 1] - values[i])})"
                for i in range(len(betas) - 1)
                if values[i + 1] > values[i]
            ]
            peak = int(np.argmax(values))
            if not rises:
                lines.append(
                    f"- measured {name} variance decreases monotonically in beta "
                    f"({_fmt(values[0])} at beta={betas[0]:g} to {_fmt(values[-1])} at beta={betas[-1]:g})."
                )
            else:
                lines.append(
                    f"- measured {name} variance is NOT monotone in beta: it rises at {', '.join(rises[:6])}"
                    f"{' ...' if len(rises) > 6 else ''}; maximum {_fmt(values[peak])} at beta={betas[peak]:g}."
                )
        lines.append("")
    is_ev = _series(rows, "is", "mean_estimate_var")[0]
    is_wv = _series(rows, "is", "mean_weight_var")[0]
    lines.append(
        f"**ordinary IS**: weight variance {_fmt(is_wv)}, estimate variance {_fmt(is_ev)} "
        f"(exact bias {_fmt(_series(rows, 'is', 'mean_bias')[0])}: 0 up to rounding, IS is unbiased)."
    )
    if betas[0] == 0.0:
        for est in ("ris-paper", "ris-exact"):
            ev0 = _series(rows, est, "mean_estimate_var")[0]
            lines.append(
                f"- {est} at beta = 0: estimate variance {_fmt(ev0)} vs IS {_fmt(is_ev)} "
                f"({'equal: the exact form is pi/b at beta = 0' if abs(ev0 - is_ev) <= 1e-4 * max(is_ev, 1e-12) else 'different: this form is not IS at beta = 0'})."
            )
    lines.append(
        f"- Theorem 1 at beta = {betas[0]:g}: {_fmt(theorem[0])}, against the IS estimate variance {_fmt(is_ev)}."
    )
    bias_paper = _series(rows, "ris-paper", "mean_bias")
    bias_exact = _series(rows, "ris-exact", "mean_bias")
    lines.append(
        f"- bias of the RIS estimate of E_pi[R] (mean over simulations): paper form in "
        f"[{_fmt(bias_paper.min())}, {_fmt(bias_paper.max())}], exact form in "
        f"[{_fmt(bias_exact.min())}, {_fmt(bias_exact.max())}] over the beta grid."
    )
    return "\n".join(lines) + "\n"


def summary_markdown(config: VarianceConfig, rows: list[dict[str, Any]], elapsed: float) -> str:
    """``summary.md``: the set-up, the verdict (``findings``) and the table of means."""
    table = markdown_rows(rows, TABLE_COLUMNS)
    return (
        '# Variance versus beta (paper section "Variance versus Beta", Theorem 1)\n\n'
        f"{config.seeds} simulations per beta, {NUM_ACTIONS} actions, {config.samples} actions A ~ b per simulation, "
        f"gamma = {config.gamma}, policy logits ~ N(0, {config.logit_scale}^2), R(a) ~ U[0, 1], seed {config.key_seed}. "
        "Variances are per simulation (over its samples), then averaged over simulations. "
        "'estimate var' is the variance of the one-sample estimate mu_beta(A) R(A) of E_pi[R]. "
        f"Wall time {elapsed:.1f} s.\n\n"
        "## What the numbers say\n\n"
        + findings(rows, config.betas)
        + "\n## Table (means over simulations; CSV has the 95% CIs)\n\n"
        + table
    )
