"""``benchmarks/time_to_return.py`` runs its RIS program one logging chunk per call, to read the clock between
chunks: its curve must be the whole run's, chunk by chunk (each call starts at its own chunk, with that chunk's
keys), not chunk 0 run again."""

from __future__ import annotations

import jax
import numpy as np
from test_gpu_queue import _load_script


def test_the_chunk_by_chunk_curve_is_the_whole_run():
    script = _load_script("benchmarks/time_to_return.py")
    args = script.parser().parse_args(
        "--env CartPole-v1 --num-envs 4 --seeds 2 --total-steps 480 --num-logs 3 --eval-episodes 2".split()
    )
    curve = script.ris_curve(args)["curve"]
    config, learner, keys, hyper = script.ris_program(args)
    _, whole = jax.jit(jax.vmap(lambda k, h: learner.run(learner.init(k, h), config.num_logs, 0)))(keys, hyper)
    assert [row["chunk"] for row in curve] == [0, 1, 2]
    np.testing.assert_array_equal([row["env_steps_per_run"] for row in curve], np.asarray(whole["env_steps"])[0])
    np.testing.assert_array_equal(np.asarray([row["eval_return"] for row in curve]).T, whole["eval_return"])
