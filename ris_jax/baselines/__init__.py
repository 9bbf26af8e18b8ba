"""Baseline learners of the paper's comparison, in the same framework as the RIS learners.

Each module offers a frozen config dataclass and ``make_train(config) -> train(key)``,
a pure function whose whole run is one ``lax.scan`` (so
``jax.jit(jax.vmap(make_train(config)))(keys)`` runs many seeds at once) and
which returns ``(final_state, metrics)`` with the metrics of
``ris_jax.loop.chunked``, and ``make_agent(config)``, whose ``learner`` follows the
library's one learner contract (``ris_jax.loop.Learner``: ``init``, ``run``, ``summary``).

``BASELINES`` maps the names of the comparison tables to ``(ConfigClass, make_train)``:

- ``a3c``: synchronous advantage actor-critic with n-step returns (A2C), ``a2c.py``;
- ``ppo``: PPO with the clipped surrogate and GAE, ``ppo.py``;
- ``pg``: REINFORCE with a softmax policy and a learned baseline, ``pg.py``;
- ``sac``: soft actor-critic with automatic temperature (continuous actions), ``sac.py``.
"""

from ris_jax.baselines import a2c, pg, ppo, sac
from ris_jax.baselines.a2c import A2CConfig
from ris_jax.baselines.common import ConfigError
from ris_jax.baselines.pg import PGConfig
from ris_jax.baselines.ppo import PPOConfig
from ris_jax.baselines.sac import SACConfig

BASELINES = {
    "a3c": (A2CConfig, a2c.make_train),
    "ppo": (PPOConfig, ppo.make_train),
    "pg": (PGConfig, pg.make_train),
    "sac": (SACConfig, sac.make_train),
}

__all__ = ["BASELINES", "A2CConfig", "ConfigError", "PGConfig", "PPOConfig", "SACConfig", "a2c", "pg", "ppo", "sac"]
