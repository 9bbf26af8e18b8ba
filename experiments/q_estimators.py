"""Off-policy Q estimators on random MDPs (paper section "Empirical Comparison
with Q-Estimators", the set-up of Precup, Sutton & Singh 2000).

100 random MDPs (`envs.random_mdp.generate_mdp`: 100 non-terminal states plus
a terminal, 2 actions, 4 random successors, rewards U[0, 1], termination
probability 0.1 per step so that episodes end), gamma = 1, alpha = 0.001,
target policy pi = (0.8, 0.2) in every state, behaviour "uniform" (0.5, 0.5)
and "different" (0.2, 0.8), 1000 episodes per MDP, each starting in a
uniformly random non-terminal state. Every estimator of
`ris_jax.q_estimators` (IS, WIS, PDIS, one-step TD, tree backup, and Q^RIS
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

    python experiments/q_estimators.py --out results/q_estimators
    python experiments/q_estimators.py --mdps 10 --episodes 200   # smaller
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time

import _common

PAPER = {"mdps": 100, "states": 100, "episodes": 1000}
BEHAVIOURS = {"uniform": 0.5, "different": 0.2}  # probability of the first action
BASELINES = ("is", "wis", "pdis", "td", "tree_backup")
LABELS = {"is": "IS", "wis": "WIS", "pdis": "PDIS", "td": "one-step TD", "tree_backup": "tree backup"}
PAPER_COMPARED = ("is", "pdis", "td", "tree_backup")  # the estimators the paper plots
WINDOW = 100


def parse_args(argv=None):
    p = _common.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="results/q_estimators", help="output folder")
    p.add_argument("--mdps", type=_common.positive_int, default=PAPER["mdps"], help="random MDPs")
    p.add_argument("--states", type=_common.positive_int, default=PAPER["states"], help="non-terminal states per MDP")
    p.add_argument("--episodes", type=_common.positive_int, default=PAPER["episodes"], help="episodes per MDP")
    p.add_argument("--full", action="store_true", help="the paper's counts: 100 MDPs x 100 states x 1000 episodes")
    p.add_argument("--alpha", type=_common.nonnegative_float, default=0.001, help="step size")
    p.add_argument("--gamma", type=_common.unit_interval, default=1.0, help="discount")
    p.add_argument("--target", type=_common.unit_interval, default=0.8, help="pi(first action)")
    p.add_argument(
        "--behaviours",
        nargs="+",
        default=list(BEHAVIOURS),
        choices=list(BEHAVIOURS),
        help="behaviour policies: uniform (0.5/0.5), different (0.2/0.8)",
    )
    p.add_argument(
        "--betas",
        type=_common.unit_interval,
        nargs="+",
        default=[0.0, 0.25, 0.5, 0.75, 1.0],
        help="beta values of Q^RIS",
    )
    p.add_argument(
        "--forms", nargs="+", default=["paper", "exact"], choices=["paper", "exact"], help="RIS weight forms"
    )
    p.add_argument(
        "--ris-modes",
        nargs="+",
        default=["single", "product"],
        choices=["single", "product"],
        help="Q^RIS variants (see ris_jax.q_estimators)",
    )
    p.add_argument(
        "--termination-prob",
        type=_common.unit_interval,
        default=0.1,
        help="extra per-step probability of the terminal (envs.random_mdp)",
    )
    p.add_argument(
        "--max-len",
        type=_common.positive_int,
        default=160,
        help="episode time limit (truncation is counted and reported)",
    )
    p.add_argument("--chunk", type=_common.positive_int, default=100, help="episodes per compiled call (progress)")
    p.add_argument("--key-seed", type=int, default=0, help="PRNG seed (MDPs, starts, episodes)")
    _common.add_quiet_option(p)
    args = p.parse_args(argv)
    if args.full:
        args.mdps, args.states, args.episodes = PAPER["mdps"], PAPER["states"], PAPER["episodes"]
    _common.check(args.termination_prob > 0, "--termination-prob must be > 0 so that episodes end")
    _common.check(len(set(args.betas)) == len(args.betas), f"--betas has duplicates: {args.betas}")
    _common.check(
        args.episodes % min(args.chunk, args.episodes) == 0,
        f"--episodes ({args.episodes}) must be a multiple of --chunk ({args.chunk})",
    )
    args.chunk = min(args.chunk, args.episodes)
    for name in ("behaviours", "forms", "ris_modes"):
        values = getattr(args, name)
        _common.check(len(set(values)) == len(values), f"--{name.replace('_', '-')} has duplicates: {values}")
    return args


@dataclasses.dataclass(frozen=True)
class Plan:
    """What one compiled program computes (static)."""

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
    import numpy as np

    from ris_jax.q_estimators import QTable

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
    import jax

    from envs.random_mdp import exact_q, generate_mdp

    def setup(seed, pi, gamma):
        key_mdps, key_episodes = jax.random.split(jax.random.PRNGKey(seed))
        mdps = jax.vmap(lambda k: generate_mdp(k, num_states, 2, 4, termination_prob))(
            jax.random.split(key_mdps, num_mdps)
        )
        q_true = jax.vmap(lambda m: exact_q(m, pi, gamma))(mdps)
        return mdps, q_true, jax.random.split(key_episodes, (num_mdps, num_episodes))

    return jax.jit(setup)


def _policy(num_states: int, first_action_prob: float):
    import numpy as np

    return np.broadcast_to(np.array([first_action_prob, 1.0 - first_action_prob]), (num_states, 2)).copy()


@functools.cache
def _compiled_chunk(plan: Plan):
    """jit(vmap over MDPs of a scan over episodes).

    (tables, keys [M, E], ...) -> (tables, mse [M, E, K], truncated [M, E], lengths [M, E]).
    """
    import jax
    import jax.numpy as jnp

    from envs.random_mdp import sample_episode
    from ris_jax.q_estimators import update_q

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


def run(args, behaviour: str):
    """MSE per MDP and episode [M, E, K], truncated-episode count, labels, mean Q^pi^2, mean length.

    The MDPs, Q^pi and the episode keys depend only on the seed, so every
    behaviour (and every estimator) is evaluated on the same MDPs.
    """
    import numpy as np

    plan = Plan(args.states, args.max_len, tuple((f, m) for f in args.forms for m in args.ris_modes), len(args.betas))
    pi = _policy(args.states, args.target)
    b = _policy(args.states, BEHAVIOURS[behaviour])
    setup = _compiled_setup(args.mdps, args.states, args.episodes, args.termination_prob)
    mdps, q_true, keys = setup(args.key_seed, pi, args.gamma)
    keys = np.asarray(keys)  # sliced on the host: no compile per slice
    tables = _initial_tables(plan, args.mdps)
    chunk = _compiled_chunk(plan)
    betas = np.asarray(args.betas, np.float64)
    errors, truncated, total_length = [], 0, 0
    start = time.time()
    for first in range(0, args.episodes, args.chunk):
        tables, chunk_errors, chunk_truncated, chunk_lengths = chunk(
            tables, keys[:, first : first + args.chunk], mdps, q_true, pi, b, betas, args.alpha, args.gamma
        )
        errors.append(np.asarray(chunk_errors))
        truncated += int(np.sum(chunk_truncated))
        total_length += int(np.sum(chunk_lengths))
        _common.progress(
            f"  {behaviour}: episodes {first + args.chunk}/{args.episodes} ({time.time() - start:.1f} s)", args.quiet
        )
    errors = np.concatenate(errors, axis=1)
    if not np.all(np.isfinite(errors)):
        bad = sorted({plan.labels(args.betas)[k] for k in np.nonzero(~np.isfinite(errors))[2]})
        _common.progress(f"  {behaviour}: non-finite MSE (overflow) for {bad}", args.quiet)
    mean_length = total_length / (args.mdps * args.episodes)
    return errors, truncated, plan.labels(args.betas), float(np.mean(np.asarray(q_true) ** 2)), mean_length


def moving_average(x, window: int = WINDOW):
    """Trailing mean over the last `window` entries of the last axis (fewer at the start)."""
    import numpy as np

    cumulative = np.cumsum(x, axis=-1)
    shifted = np.concatenate([np.zeros_like(cumulative[..., :window]), cumulative[..., :-window]], axis=-1)
    counts = np.minimum(np.arange(1, x.shape[-1] + 1), window)
    return (cumulative - shifted[..., : x.shape[-1]]) / counts


def plot(curves, labels, behaviour, args, path):
    import numpy as np

    plt = _common.pyplot()
    groups = [(f, m) for f in args.forms for m in args.ris_modes]
    cols = min(2, len(groups))
    rows = (len(groups) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.2 * cols, 4.2 * rows), squeeze=False)
    episodes = np.arange(1, curves.shape[-1] + 1)
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(args.betas)))
    for ax, (form, mode) in zip(axes.flat, groups):
        for k, name in enumerate(BASELINES):
            ax.plot(episodes, curves[k], color=f"C{k}", ls="--", lw=1.2, label=LABELS[name])
        for j, beta in enumerate(args.betas):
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
    return _common.save_figure(fig, path)


def verdict(final, labels, behaviour):
    """Markdown lines on the paper's claim "Q^RIS has lower MSE than all but tree backup".

    The claim has two parts, tested per Q^RIS variant with paired 95% CIs of
    the per-MDP final-MSE differences (no multiple-comparison correction):
    (A) Q^RIS is below IS, PDIS and one-step TD; (B) tree backup is below Q^RIS.
    """
    import numpy as np

    from ris_jax.stats import mean_ci95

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


def main(argv=None) -> int:
    args = parse_args(argv)
    out = _common.prepare_out(args.out)
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from ris_jax.stats import mean_ci95

    wall_start = time.time()
    _common.progress(
        f"q_estimators: {args.mdps} MDPs x {args.states} states x {args.episodes} episodes, "
        f"alpha {args.alpha}, gamma {args.gamma}, seed {args.key_seed}",
        args.quiet,
    )
    curve_rows, final_rows, per_mdp_rows, md_sections, truncation = [], [], [], [], {}
    for behaviour in args.behaviours:
        start = time.time()
        errors, truncated, labels, mean_q_sq, mean_length = run(args, behaviour)
        visits = args.episodes * mean_length / (args.states * 2)
        truncation[behaviour] = truncated
        mean_curve = moving_average(errors.mean(axis=0).T)  # [K, E]
        final = errors[:, -min(WINDOW, args.episodes) :, :].mean(axis=1)  # [M, K]
        per_mdp_rows += [
            {"behaviour": behaviour, "mdp": m, "estimator": label, "final_mse": float(final[m, k])}
            for m in range(final.shape[0])
            for k, label in enumerate(labels)
        ]
        for k, label in enumerate(labels):
            for e in range(args.episodes):
                curve_rows.append(
                    {
                        "behaviour": behaviour,
                        "estimator": label,
                        "episode": e + 1,
                        "mse_moving_average": float(mean_curve[k, e]),
                        "mse": float(errors[:, e, k].mean()),
                    }
                )
        if args.mdps >= 2:
            means, cis = mean_ci95(final, axis=0)
        else:
            means, cis = final[0], np.full(len(labels), np.nan)
        ranks = np.argsort(np.argsort(means)) + 1
        floor = (1.0 - args.alpha) ** (2 * visits) * mean_q_sq
        median_final = float(np.median([means[k] for k, label in enumerate(labels) if label != "WIS"]))
        for k, label in enumerate(labels):
            final_rows.append(
                {
                    "behaviour": behaviour,
                    "estimator": label,
                    "final_mse": float(means[k]),
                    "ci95": float(cis[k]),
                    "rank": int(ranks[k]),
                }
            )
        plot(mean_curve, labels, behaviour, args, out / f"q_estimators_{behaviour}.png")
        table = _common.markdown_table(
            ["rank", "estimator", "final MSE", "95% CI"],
            [(int(ranks[k]), labels[k], float(means[k]), float(cis[k])) for k in np.argsort(means)],
        )
        lines = verdict(final, labels, behaviour) if args.mdps >= 2 else ["- (one MDP: no CI, no verdict)"]
        md_sections.append(
            f"## Behaviour {behaviour} (b = {BEHAVIOURS[behaviour]}/{1 - BEHAVIOURS[behaviour]:.1f})\n\n"
            f"Initial MSE (Q = 0) = mean Q^pi^2 = {mean_q_sq:.4g}; truncated episodes: {truncated} of "
            f"{args.mdps * args.episodes}; mean episode length {mean_length:.2f}; {time.time() - start:.1f} s. "
            f"Each (s, a) is updated about {visits:.3g} times in {args.episodes} episodes; even a noise-free "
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
    _common.write_csv(out / "q_estimators_curves.csv", curve_rows)
    _common.write_csv(out / "q_estimators_final.csv", final_rows)
    _common.write_csv(out / "q_estimators_per_mdp.csv", per_mdp_rows)  # the raw data of every final MSE
    elapsed = time.time() - wall_start
    header = (
        '# Off-policy Q estimators on random MDPs (paper section "Empirical Comparison with Q-Estimators")\n\n'
        f"{args.mdps} MDPs x {args.states} non-terminal states, 2 actions, 4 successors, termination "
        f"probability {args.termination_prob}, time limit {args.max_len}; gamma = {args.gamma}, alpha = {args.alpha}, "
        f"pi = {args.target}/{1 - args.target:.1f}; {args.episodes} episodes per MDP from uniform random start "
        f"states; Q = 0 initially; offline every-visit updates. MSE over all non-terminal (s, a) against exact Q^pi, "
        f"averaged over MDPs; final MSE = mean of the last {min(WINDOW, args.episodes)} episodes, 95% CI over MDPs. "
        f"Q^RIS: betas {args.betas}, forms {args.forms}, modes {args.ris_modes} (definitions in "
        f"ris_jax/q_estimators.py). Seed {args.key_seed}. Wall time {elapsed:.1f} s.\n\n"
    )
    _common.write_markdown(out / "summary.md", header + "\n".join(md_sections))
    _common.write_config(
        out / "config.json",
        {
            "experiment": "q_estimators",
            **vars(args),
            "behaviours": {b: BEHAVIOURS[b] for b in args.behaviours},
            "truncated_episodes": truncation,
            "wall_time_s": round(elapsed, 2),
        },
    )
    _common.progress(f"wrote {out} ({elapsed:.1f} s)", args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
