"""Where beta matters: RIS-off-PAC over behaviours x betas x seeds, with plain and truncated IS beside it.

A regime is an environment, a RIS weight form (``exact``, the paper's eq. 4
``paper``) and a behaviour: the mixture b = (1 - g) pi + g u at gap g, or
the uniform behaviour (g = 1, b = u whatever pi). Per environment, four
compiled programs (``ris_jax.run.grid.Grid``): RIS in each form over gaps x
betas x seeds, IS and truncated IS over gaps x seeds; seed s has the same
key in every program and group (common random numbers). Per regime: pi's
final evaluation return and the mean weight variance per beta, Kruskal-Wallis
across betas and a trend test (Kendall's tau of the runs' returns against
beta), each family Holm-corrected (``TEST_FAMILIES``, fixed before any run),
the best beta with a bootstrap interval, and the weight-variance reduction
against beta = 0. ``experiments/regime_map.py`` runs it and writes the files;
docs/RESULTS.md ("Where beta matters") reads the stored study.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ris_jax.core import power
from ris_jax.core.errors import ConfigError
from ris_jax.core.stats import holm, kruskal, trend
from ris_jax.learners.config import TrainConfig, config_to_dict
from ris_jax.learners.fields import (
    check_fields,
    check_integer,
    check_pairs,
    check_positive_int,
    check_unit_values,
    names_from,
    static,
)
from ris_jax.run import grid as grid_lib
from ris_jax.run import store
from ris_jax.run.grid import Grid
from ris_jax.studies import figures
from ris_jax.studies.analysis import diverged, markdown_rows, mean_ci

ALPHA = 0.05
"""The family-wise error rate of each test family."""

# Each environment's learner: the library's RIS-off-PAC defaults, at a budget where pi is still learning
# (CartPole-v1 at 100k steps reaches 350-470 near on-policy, below the 500 cap that would hide differences);
# on Pendulum-v1 (Gaussian pi) a faster actor step, as 1e-3 barely moves the return in 200k steps.
TASKS: dict[str, TrainConfig] = {
    "CartPole-v1": TrainConfig(env="CartPole-v1", total_steps=100_000, num_logs=10),
    "Pendulum-v1": TrainConfig(env="Pendulum-v1", total_steps=200_000, num_logs=10, actor_lr=3e-3),
}

WEIGHTINGS: dict[str, dict[str, str]] = {
    "ris-exact": {"weight": "ris", "form": "exact"},
    "ris-paper": {"weight": "ris", "form": "paper"},
    "is": {"weight": "is"},
    "truncated-is": {"weight": "truncated-is"},
}
"""The estimators of a study, each one compiled program per environment; the RIS ones also run over beta."""
RIS_WEIGHTINGS = ("ris-exact", "ris-paper")
UNIFORM_GAP = 1.0

TEST_FAMILIES = (
    "Kruskal-Wallis across the betas of pi's final evaluation return (seed values), one test per "
    "environment x RIS form x behaviour, Holm-corrected over all of them at family-wise level 0.05",
    "Kendall's tau of pi's final evaluation return against beta over the runs of a regime (tau-b, ties in beta), "
    "one test per regime, Holm-corrected over all of them at family-wise level 0.05 (a family of its own)",
)


def _check_axis(field: str, values: Any) -> None:
    """At least 2 numbers in [0, 1], increasing (the x axis of a regime's line)."""
    check_unit_values(field, values)
    if len(values) < 2 or list(values) != sorted(values):
        raise ConfigError(f"{field}={values!r} is not allowed; give at least 2 numbers in increasing order")


@dataclasses.dataclass(frozen=True)
class RegimeMapConfig:
    """What a regime-map study runs; validated at construction (``ConfigError`` naming the bad field)."""

    envs: tuple[str, ...] = static(tuple(TASKS), "environments of the study", check=names_from(tuple(TASKS)))
    weightings: tuple[str, ...] = static(
        tuple(WEIGHTINGS),
        "estimators, one program each per environment: ris-exact, ris-paper (over beta), is, truncated-is",
        check=names_from(tuple(WEIGHTINGS)),
    )
    gaps: tuple[float, ...] = static(
        (0.05, 0.3, 0.6, 0.9, UNIFORM_GAP),
        "behaviours: mixture gaps g of b = (1-g) pi + g uniform; g = 1 is the uniform behaviour",
        check=_check_axis,
    )
    betas: tuple[float, ...] = static(
        (0.0, 0.2, 0.5, 0.8, 1.0), "RIS betas, beta = 0 first (the variance reference)", check=_check_axis
    )
    seeds: int = static(24, "seeds per grid point (the same keys in every program and group)", check=check_positive_int)
    key_seed: int = static(0, "seed s runs with key s of split(PRNGKey(key_seed), seeds)", check=check_integer)
    segments: int = static(5, "saves per program (resume points); must divide every task's num_logs")
    overrides: tuple[tuple[str, Any], ...] = static(
        (), "FIELD=VALUE pairs replacing fields of every task's TrainConfig (small test studies)", check=check_pairs
    )

    def __post_init__(self):
        check_fields(self)
        if not set(RIS_WEIGHTINGS) & set(self.weightings):
            raise ConfigError(f"weightings={self.weightings!r} is not allowed; give at least one of {RIS_WEIGHTINGS}")
        if self.betas[0] != 0.0:
            raise ConfigError(f"betas={self.betas!r} is not allowed; the first must be 0 (the variance reference)")
        if self.seeds < 3:
            raise ConfigError(f"seeds={self.seeds!r} is not allowed; a regime's statistics need at least 3")
        self.grids()  # every program is a valid grid, or ConfigError names the problem

    def task(self, env: str) -> TrainConfig:
        """The learner of ``env``: its ``TASKS`` entry with ``overrides``."""
        try:
            return dataclasses.replace(TASKS[env], **dict(self.overrides))
        except TypeError as err:
            raise ConfigError(f"overrides={self.overrides!r} is not allowed: {err}") from None

    def grids(self) -> dict[str, Grid]:
        """``{<env>_<weighting>: Grid}`` in run order: RIS over gaps x betas, the IS kinds over gaps."""
        grids = {}
        for env in self.envs:
            for name in self.weightings:
                fields = WEIGHTINGS[name]
                axes = {"gap": self.gaps, **({"beta": self.betas} if name in RIS_WEIGHTINGS else {})}
                config = dataclasses.replace(self.task(env), algo="ris-off-pac", **fields)
                grids[program_name(env, name)] = Grid(
                    config, axes, self.seeds, key_seed=self.key_seed, segments=self.segments
                )
        return grids

    @property
    def num_tests(self) -> int:
        """The size of each test family: one test per environment x RIS form x behaviour."""
        return len(self.envs) * len(self.ris_weightings) * len(self.gaps)

    @property
    def ris_weightings(self) -> tuple[str, ...]:
        return tuple(w for w in self.weightings if w in RIS_WEIGHTINGS)


def program_name(env: str, weighting: str) -> str:
    return f"{env}_{weighting}"


def regime_label(gap: float) -> str:
    return "uniform" if gap == UNIFORM_GAP else f"gap {gap:g}"


def run(
    config: RegimeMapConfig,
    out: Path,
    on_chunk: Callable[[grid_lib.Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, float]]:
    """Every program of ``config`` in ``out`` (locked; ``runs_<name>.npz``, resumed from its checkpoints, a
    finished one reused); ``should_stop()``, asked after every chunk, stops there once saved
    (``grid.Stopped``). Returns ``({name: metrics}, {name: wall seconds})``."""
    results, timings = {}, {}
    with store.folder_lock(out):
        for name, grid in config.grids().items():
            start = time.perf_counter()
            results[name] = grid_lib.run_grid(grid, out, name, on_chunk=on_chunk, should_stop=should_stop)
            timings[name] = round(time.perf_counter() - start, 2)
    return results, timings


# --------------------------------------------------------------------------- analysis


def per_run(metrics: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-run scalars ``[runs]``: ``eval_return`` (pi, last chunk), ``weight_var`` (mean over chunks),
    ``weight_max``, ``finite``, and the ``gap`` / ``beta`` (NaN for the IS kinds) / ``seed`` columns."""
    runs = len(metrics["seed"])
    return {
        "gap": np.asarray(metrics["gap"], np.float64),
        "beta": np.asarray(metrics["beta"], np.float64) if "beta" in metrics else np.full(runs, np.nan),
        "seed": np.asarray(metrics["seed"]),
        "eval_return": np.asarray(metrics["eval_return"][:, -1], np.float64),
        "weight_var": np.mean(np.asarray(metrics["weight_var"], np.float64), axis=1),
        "weight_max": np.max(np.asarray(metrics["weight_max"], np.float64), axis=1),
        "finite": ~diverged(metrics),
    }


def _bootstrap_best(samples: list[np.ndarray], betas, reps: int, seed: int) -> tuple[float, float]:
    """The 2.5% and 97.5% percentiles of the best beta (highest mean) over seed resamples within each beta."""
    rng = np.random.default_rng(seed)
    means = np.stack([x[rng.integers(0, x.size, size=(reps, x.size))].mean(axis=1) for x in samples], axis=1)
    best = np.asarray(betas, np.float64)[np.argmax(means, axis=1)]
    low, high = np.percentile(best, [2.5, 97.5], method="inverted_cdf")
    return float(low), float(high)


def _pooled_sd(samples: list[np.ndarray]) -> float:
    """The within-beta standard deviation pooled over the betas (ddof 1 in each)."""
    dof = sum(x.size - 1 for x in samples)
    return float(np.sqrt(sum(np.sum((x - x.mean()) ** 2) for x in samples) / dof)) if dof > 0 else float("nan")


def regime_rows(config: RegimeMapConfig, results: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, list[dict]]:
    """``{"betas": rows per (env, form, behaviour, beta), "regimes": one row per regime, "baselines": rows per
    (env, IS kind, behaviour)}``; the tests' p-values raw and Holm-adjusted over ``config.num_tests``."""
    per_beta, regimes, baselines = [], [], []
    for env in config.envs:
        for weighting in config.weightings:
            scores = per_run(results[program_name(env, weighting)])
            for gap in config.gaps:
                here = (scores["gap"] == np.float32(gap)) & scores["finite"]
                nonfinite = int(np.sum((scores["gap"] == np.float32(gap)) & ~scores["finite"]))
                if weighting not in RIS_WEIGHTINGS:
                    mean, half = mean_ci(scores["eval_return"][here])
                    baselines.append(
                        {
                            "env": env,
                            "weight": weighting,
                            "regime": regime_label(gap),
                            "gap": gap,
                            "seeds": int(here.sum()),
                            "eval_mean": mean,
                            "eval_ci95": half,
                            "weight_var": float(np.mean(scores["weight_var"][here])),
                            "weight_max": float(np.max(scores["weight_max"][here])),
                            "nonfinite": nonfinite,
                        }
                    )
                    continue
                regimes.append(_regime(config, env, weighting, gap, scores, here, nonfinite, per_beta))
    for key in ("kruskal_p", "trend_p"):
        adjusted = holm(np.asarray([r[key] for r in regimes], np.float64))
        for row, value in zip(regimes, adjusted, strict=True):
            row[key.replace("_p", "_holm")] = float(value)
    for row in regimes:
        row["beta_matters"] = bool(row["kruskal_holm"] < ALPHA)
    return {"betas": per_beta, "regimes": regimes, "baselines": baselines}


def _regime(config, env, weighting, gap, scores, here, nonfinite, per_beta) -> dict[str, Any]:
    """One regime's row (and its per-beta rows, appended to ``per_beta``)."""
    betas = config.betas
    samples = [scores["eval_return"][here & (scores["beta"] == np.float32(b))] for b in betas]
    variances = [float(np.mean(scores["weight_var"][here & (scores["beta"] == np.float32(b))])) for b in betas]
    means = []
    for beta, sample, variance in zip(betas, samples, variances, strict=True):
        mean, half = mean_ci(sample)
        means.append(mean)
        per_beta.append(
            {
                "env": env,
                "form": WEIGHTINGS[weighting]["form"],
                "regime": regime_label(gap),
                "gap": gap,
                "beta": beta,
                "seeds": int(sample.size),
                "eval_mean": mean,
                "eval_ci95": half,
                "weight_var": variance,
                "weight_var_reduction": 1.0 - variance / variances[0] if variances[0] > 0 else float("nan"),
            }
        )
    try:
        _, kruskal_p = kruskal(*samples)
    except ValueError:  # every return identical (or a beta without finite runs): no test
        kruskal_p = float("nan")
    run_betas = np.concatenate([np.full(x.size, b) for b, x in zip(betas, samples, strict=True)])
    tau = trend(run_betas, np.concatenate(samples))
    best = int(np.nanargmax(means))
    low, high = _bootstrap_best(samples, betas, reps=2000, seed=config.key_seed)
    sd = _pooled_sd(samples)
    spread = power.detectable_spread(len(betas), config.seeds, ALPHA / config.num_tests)
    return {
        "env": env,
        "form": WEIGHTINGS[weighting]["form"],
        "regime": regime_label(gap),
        "gap": gap,
        "seeds": min(x.size for x in samples),
        "nonfinite": nonfinite,
        "kruskal_p": kruskal_p,
        "trend_tau": tau["tau"],
        "trend_p": tau["p"],
        "best_beta": float(betas[best]),
        "best_beta_low": low,
        "best_beta_high": high,
        "best_mean": means[best],
        "best_ci95": mean_ci(samples[best])[1],
        "beta0_mean": means[0],
        "beta1_mean": means[-1],
        "range_of_means": float(np.nanmax(means) - np.nanmin(means)),
        "pooled_sd": sd,
        "detectable_range": spread * sd,
        "weight_var_beta0": variances[0],
        "weight_var_reduction_at_best": 1.0 - variances[best] / variances[0] if variances[0] > 0 else float("nan"),
    }


def design_text(config: RegimeMapConfig) -> str:
    """The test families, their correction, the smallest attainable adjusted p and the detectable effect."""
    k, n, m = len(config.betas), config.seeds, config.num_tests
    min_p = power.kruskal_min_p(k, n)
    spread = power.detectable_spread(k, n, ALPHA / m)
    return (
        f"Test families, fixed before the runs: (1) {TEST_FAMILIES[0]}; (2) {TEST_FAMILIES[1]}. Each family has "
        f"{m} tests. With {k} betas x {n} seeds the smallest Kruskal-Wallis p is {min_p:.2g} (completely "
        f"separated betas), so the smallest Holm-adjusted p is {min(1.0, m * min_p):.2g}, below {ALPHA}. At "
        f"Holm's first step (level {ALPHA}/{m}) the test detects with {power.TARGET_POWER:.0%} power a range of "
        f"the beta means of {spread:.2f} seed standard deviations (least favourable configuration, normal "
        f"noise, simulated: `ris_jax.core.power`); each regime's row converts it to returns with its pooled seed SD."
    )


def _fmt(x: float, spec: str = ".3g") -> str:
    return "--" if not np.isfinite(x) else f"{x:{spec}}"


def regime_table(rows: list[dict[str, Any]]) -> str:
    """The markdown table of the regimes: one row per (environment, form, behaviour)."""
    shown = [
        {
            **r,
            "beta matters?": (
                f"**yes** (Holm p {_fmt(r['kruskal_holm'], '.2g')})"
                if r["beta_matters"]
                else f"no (Holm p {_fmt(r['kruskal_holm'], '.2g')})"
            ),
            "trend": f"tau {_fmt(r['trend_tau'], '.2f')}, Holm p {_fmt(r['trend_holm'], '.2g')}",
            "best beta [95% bootstrap]": f"{r['best_beta']:g} [{r['best_beta_low']:g}, {r['best_beta_high']:g}]",
            "return at best": f"{r['best_mean']:.1f} ± {_fmt(r['best_ci95'], '.1f')}",
            "beta 0 / beta 1": f"{r['beta0_mean']:.1f} / {r['beta1_mean']:.1f}",
            "range (detectable)": f"{r['range_of_means']:.1f} ({r['detectable_range']:.1f})",
            "weight var beta 0 (cut at best)": (
                f"{r['weight_var_beta0']:.3g} ({_fmt(100 * r['weight_var_reduction_at_best'], '.0f')}%)"
            ),
        }
        for r in rows
    ]
    return markdown_rows(
        shown,
        [
            "env",
            "form",
            "regime",
            "seeds",
            "beta matters?",
            "trend",
            "best beta [95% bootstrap]",
            "return at best",
            "beta 0 / beta 1",
            "range (detectable)",
            "weight var beta 0 (cut at best)",
        ],
    )


def baseline_table(rows: list[dict[str, Any]]) -> str:
    """The markdown table of plain and truncated IS per (environment, behaviour)."""
    shown = [
        {
            **r,
            "final return": f"{r['eval_mean']:.1f} ± {_fmt(r['eval_ci95'], '.1f')}",
            "weight var": f"{r['weight_var']:.3g}",
            "largest weight": f"{r['weight_max']:.3g}",
        }
        for r in rows
    ]
    return markdown_rows(shown, ["env", "weight", "regime", "seeds", "final return", "weight var", "largest weight"])


def findings(rows: list[dict[str, Any]]) -> list[str]:
    """One line per environment and form: in which regimes beta matters, and which way."""
    lines = []
    for env in dict.fromkeys(r["env"] for r in rows):
        for form in dict.fromkeys(r["form"] for r in rows):
            these = [r for r in rows if r["env"] == env and r["form"] == form]
            matters = [r for r in these if r["beta_matters"]]
            if not matters:
                largest = max(these, key=lambda r: r["range_of_means"])
                lines.append(
                    f"- {env}, {form} weight: beta matters in none of the {len(these)} behaviours (Holm p >= "
                    f"{ALPHA}); the largest range of means, {largest['range_of_means']:.1f} ({largest['regime']}), "
                    f"is below what the test detects there ({largest['detectable_range']:.1f})."
                )
                continue
            parts = [
                f"{r['regime']} (best beta {r['best_beta']:g}: {r['best_mean']:.1f} against {r['beta0_mean']:.1f} at "
                f"beta 0 and {r['beta1_mean']:.1f} at beta 1; Holm p {r['kruskal_holm']:.2g})"
                for r in matters
            ]
            lines.append(
                f"- {env}, {form} weight: beta matters in {len(matters)} of {len(these)} behaviours: "
                + "; ".join(parts)
                + "."
            )
    return lines


def strongest(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The regime with the smallest Kruskal-Wallis p (the largest separation of the betas)."""
    return min(rows, key=lambda r: (np.nan_to_num(r["kruskal_p"], nan=2.0), -r["range_of_means"]))


def summary_markdown(config: RegimeMapConfig, tables: dict[str, list[dict]], timings, elapsed: float) -> str:
    """``summary.md``: the set-up, the design, the regimes, plain and truncated IS, the findings."""
    tasks = "; ".join(
        f"{env}: {config.task(env).env_steps:,} env steps per run, actor_lr {config.task(env).actor_lr:g}, "
        f"{config.task(env).eval_episodes} evaluation episodes"
        for env in config.envs
    )
    cost = ", ".join(f"{name} {seconds:.0f} s" for name, seconds in timings.items())
    top = strongest(tables["regimes"])
    return (
        "# Where beta matters: the regime map\n\n"
        f"RIS-off-PAC, behaviours {', '.join(regime_label(g) for g in config.gaps)}, betas "
        f"{', '.join(f'{b:g}' for b in config.betas)}, {config.seeds} seeds (key s of split(PRNGKey("
        f"{config.key_seed}), {config.seeds}) in every program); {tasks}. Plain IS and truncated IS "
        f"(c = 1), where the study has them, run on the same behaviours and seeds. Score: pi's evaluation return at the end of the run.\n\n"
        f"Wall time {elapsed:.0f} s ({cost}).\n\n"
        + design_text(config)
        + "\n\n## Findings\n\n"
        + "\n".join(findings(tables["regimes"]))
        + f"\n- The strongest regime: {top['env']}, {top['form']} weight, {top['regime']} (Kruskal-Wallis p "
        f"{top['kruskal_p']:.2g}).\n\n## Regimes\n\n`range (detectable)`: the range of the beta means, and the "
        "range the test detects with 80% power at this seed count. `weight var beta 0 (cut at best)`: the mean "
        "per-batch weight variance at beta 0, and how much lower it is at the best beta.\n\n"
        + regime_table(tables["regimes"])
        + ("\n## Plain and truncated IS\n\n" + baseline_table(tables["baselines"]) if tables["baselines"] else "")
        + "\n![regime map](regime_map.png)\n"
    )


def plot(config: RegimeMapConfig, tables: dict[str, list[dict]], out: Path) -> Path:
    """``regime_map.png``: pi's final return (top) and the weight variance (bottom) against beta, one line
    per behaviour, a column per environment and form; plain IS and truncated IS as markers beside the axis."""
    plt = figures.pyplot()
    columns = [(env, WEIGHTINGS[w]["form"]) for env in config.envs for w in config.ris_weightings]
    fig, axes = plt.subplots(2, len(columns), figsize=(4.2 * len(columns), 7.5), squeeze=False)
    cmap = plt.get_cmap("viridis", len(config.gaps))
    left, right = -0.18, 1.18  # where plain IS and truncated IS are drawn
    for col, (env, form) in enumerate(columns):
        for i, gap in enumerate(config.gaps):
            rows = [r for r in tables["betas"] if r["env"] == env and r["form"] == form and r["gap"] == gap]
            shift = (i - (len(config.gaps) - 1) / 2) * 0.012  # sideways, so that the error bars do not overlap
            betas = [r["beta"] + shift for r in rows]
            colour = cmap(i)
            axes[0, col].errorbar(
                betas,
                [r["eval_mean"] for r in rows],
                yerr=[r["eval_ci95"] for r in rows],
                marker="o",
                ms=3,
                capsize=2,
                color=colour,
                label=regime_label(gap),
            )
            axes[1, col].plot(betas, [r["weight_var"] for r in rows], marker="o", ms=3, color=colour)
            for b in (r for r in tables["baselines"] if r["env"] == env and r["gap"] == gap):
                x, marker = {"is": (left, "s"), "truncated-is": (right, "^")}[b["weight"]]
                axes[0, col].errorbar(
                    x + shift, b["eval_mean"], yerr=b["eval_ci95"], marker=marker, color=colour, capsize=2
                )
                axes[1, col].plot(x + shift, b["weight_var"], marker=marker, color=colour)
        axes[0, col].set_title(f"{env}, {form} weight")
        axes[1, col].set_yscale("symlog", linthresh=1e-3)  # beta = 1 gives a variance of exactly 0
        for row, label in enumerate(("pi's final evaluation return", "weight variance per batch")):
            ax = axes[row, col]
            ax.set_xticks([left, *config.betas, right], ["IS", *(f"{b:g}" for b in config.betas), "TIS"])
            ax.set_xlabel("beta")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, title="behaviour", title_fontsize=7)
    fig.suptitle("Where beta matters: mean and 95% CI over seeds (IS, TIS: plain and truncated IS)")
    fig.tight_layout()
    return figures.save_figure(fig, out / "regime_map.png")


def save_per_run(path: Path, results: Mapping[str, Mapping[str, np.ndarray]]) -> Path:
    """Every run's scalars (``per_run``) of every program, as ``<program>/<name>`` arrays (compressed npz)."""
    arrays = {f"{name}/{key}": value for name, metrics in results.items() for key, value in per_run(metrics).items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        np.savez_compressed(path, **arrays)
    return path


def config_record(config: RegimeMapConfig, timings, elapsed: float, tables: dict[str, list[dict]]) -> dict[str, Any]:
    """What ``config.json`` records: the study, every program's exact ``TrainConfig`` and axes, the test
    families, the timings and each regime's verdict."""
    return {
        "experiment": "regime_map",
        "study": config_to_dict(config),
        "seed_rule": "seed s uses key s of jax.random.split(PRNGKey(key_seed), seeds) in every program and group",
        "test_families": list(TEST_FAMILIES),
        "tests_per_family": config.num_tests,
        "programs": {
            name: {"train_config": config_to_dict(g.config), "axes": dict(g.axes), "runs": g.num_runs}
            for name, g in config.grids().items()
        },
        "timings_s": timings,
        "wall_time_s": round(elapsed, 2),
        "beta_matters": {f"{r['env']} {r['form']} {r['regime']}": r["beta_matters"] for r in tables["regimes"]},
    }
