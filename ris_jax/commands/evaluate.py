"""Evaluate a saved policy of a sweep or a comparison: episodes of pi, their mean return and 95% CI; optionally a video.

Every sweep (``ris-jax-sweep``, the gap factor, stable learning) saves the final
policy of each run in ``FOLDER/policies/<algo>/``, and a comparison
(``ris-jax-compare``) that of every program in ``FOLDER/policies/<task>_<algo>/``
(``ris_jax.run.policy_io``). ``--deterministic`` acts greedily instead of
sampling pi.
A run on an own environment recorded its ``--import`` modules in
``FOLDER/config.json``: they are imported again (from the current folder or
``sys.path``, a ``.py`` file by its path), unless ``--import`` names others.

    ris-jax-evaluate results/sweep_beta/CartPole-v1 --algo ris-off-pac --beta 0.5 --seed 0
    ris-jax-evaluate FOLDER --algo ris-off-pac --beta 0 --video out.mp4   # MuJoCo envs (Humanoid)

(``python experiments/evaluate.py`` is the same command from a checkout.)

``--video`` renders one episode with MuJoCo's own renderer, headless
(``MUJOCO_GL=egl`` unless set; ``osmesa`` also works where installed); where
rendering is impossible it exits with one line saying why.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# MuJoCo reads its OpenGL backend when first imported: headless EGL unless the user chose another.
os.environ.setdefault("MUJOCO_GL", "egl")

from ris_jax.commands import common  # noqa: E402  (after MUJOCO_GL: nothing may import mujoco first)

SCRIPT = "evaluate.py"
"""The name in messages when ``main`` is called in-process (``common.command_name``)."""


def parse_args(argv: list[str] | None = None):
    p = common.ArgumentParser(prog=common.command_name(SCRIPT), description=__doc__.split("\n\n")[0])
    p.add_argument("folder", help="a sweep's or a comparison's output folder (holding policies/<name>/)")
    p.add_argument(
        "--algo",
        default=None,
        help="which saved grid: a sweep's algorithm, a comparison's <task>_<algo> (default: the only one saved)",
    )
    p.add_argument("--beta", type=float, default=None, help="the run's beta (may be left out when one was swept)")
    p.add_argument(
        "--step-scale",
        type=float,
        default=None,
        help="the run's step-size multiplier (a comparison's tuning program; may be left out when one was run)",
    )
    p.add_argument("--seed", type=int, default=0, help="the run's seed")
    p.add_argument("--episodes", type=common.positive_int, default=100, help="evaluation episodes")
    p.add_argument("--key", type=int, default=0, help="PRNG seed of the evaluation (jax.random.PRNGKey(KEY))")
    p.add_argument(
        "--deterministic",
        action="store_true",
        help="act greedily: the argmax of the logits, the Gaussian's mean (SAC: its squashed mean) instead of a sample",
    )
    p.add_argument("--video", default=None, help="render one episode into this .mp4 or .gif (MuJoCo envs)")
    p.add_argument("--video-steps", type=common.positive_int, default=1000, help="longest video, in env steps")
    p.add_argument("--width", type=common.positive_int, default=480, help="video width in pixels")
    p.add_argument("--height", type=common.positive_int, default=360, help="video height in pixels")
    common.add_import_option(p)
    args = p.parse_args(argv)
    if not args.imports:
        _import_recorded(Path(args.folder))
    return args


def _import_recorded(folder: Path) -> None:
    """Imports the modules that the run of ``folder`` recorded in its ``config.json`` (``imports``: its
    ``--import``); one line naming them on failure. A folder without them (or without a config.json) has none."""
    from ris_jax.run import store

    path = folder / "config.json"
    if not path.is_file():
        return
    try:
        modules = store.load_json(path).get("imports") or []
    except ValueError as err:  # a damaged config.json: the policy files carry their own checksums
        common.fail(f"{common.command_name(SCRIPT)}: {err}")
    common.import_modules(modules, common.command_name(SCRIPT), recorded_in=path)


def main(argv: list[str] | None = None) -> int:
    """Print the evaluation; 0 when done, 2 (one line on stderr) on a bad folder, run or a machine that cannot render."""
    args = parse_args(argv)
    from ris_jax.learners.config import ConfigError
    from ris_jax.run import grid, policy_io
    from ris_jax.studies import analysis

    folder = Path(args.folder)
    algo = args.algo
    if algo is None:
        saved = sorted(p.parent.name for p in (folder / "policies").glob("*/policy.json"))
        common.check(
            bool(saved), f"{common.command_name(SCRIPT)}: no saved policies in {folder} (policies/<algo>/policy.json)"
        )
        common.check(
            len(saved) == 1, f"{common.command_name(SCRIPT)}: give --algo, one of the saved {saved} in {folder}"
        )
        algo = saved[0]
    try:
        saved = policy_io.load_policies(folder, algo)
        given = {"beta": args.beta, grid.STEP_SCALE: args.step_scale}
        selection = {axis: value for axis, value in given.items() if value is not None}
        run = saved.index(**selection, **{saved.record["seed_name"]: args.seed})
    except ConfigError as err:
        common.fail(f"{common.command_name(SCRIPT)}: {err}")
    import jax
    import numpy as np

    from ris_jax.learners.evaluation import evaluate_policy

    act = saved.act_fn(run, deterministic=args.deterministic)
    key = jax.random.PRNGKey(args.key)
    label = ", ".join(f"{name}={values[run]:g}" for name, values in saved.runs.items())
    if args.video:
        from ris_jax.run import rendering

        try:
            video = rendering.render_rollout(
                args.video,
                jax.random.fold_in(key, 1),
                saved.env,
                saved.env_params,
                act,
                steps=args.video_steps,
                width=args.width,
                height=args.height,
            )
        except rendering.RenderError as err:
            common.fail(f"{common.command_name(SCRIPT)}: --video: {err}")
        print(
            f"video: {video['path']}: {video['frames']} frames at {video['fps']:.0f} fps, "
            f"episode return {video['return']:.1f} over {video['length']} steps"
        )
    evaluate = jax.jit(lambda k: evaluate_policy(k, saved.env, saved.env_params, act, args.episodes))
    returns, lengths = (np.asarray(x, np.float64) for x in evaluate(key))
    mean, half = analysis.mean_ci(returns)
    print(
        f"{saved.config.env} {algo} ({label}{', deterministic' if args.deterministic else ''}): "
        f"{args.episodes} episodes, return {mean:.1f} "
        f"(95% CI {mean - half:.1f} to {mean + half:.1f}), mean length {lengths.mean():.1f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
