"""Baseline learners of the paper's comparison, in the same framework as the RIS learners.

Each module offers a frozen config dataclass on marked fields (``ris_jax.learners.fields``),
``make_learner(config)``, a ``ris_jax.learners.loop.Learner`` on ``ris_jax.learners.loop.chunked``,
and ``make_train(config) -> train(key, hyper=None)``, its whole run as one
``lax.scan`` (so ``jax.jit(jax.vmap(make_train(config)))(keys)`` runs many
seeds at once). ``ris_jax.learners.registry`` names them as the comparison tables do:

- ``a3c``: synchronous advantage actor-critic with n-step returns (A2C), ``a2c.py``;
- ``ppo``: PPO with the clipped surrogate and GAE, ``ppo.py``;
- ``pg``: REINFORCE with a softmax policy and a learned baseline, ``pg.py``;
- ``sac``: soft actor-critic with automatic temperature (continuous actions), ``sac.py``.
"""

from ris_jax.core.errors import ConfigError
from ris_jax.learners.baselines import a2c, pg, ppo, sac
from ris_jax.learners.baselines.a2c import A2CConfig
from ris_jax.learners.baselines.pg import PGConfig
from ris_jax.learners.baselines.ppo import PPOConfig
from ris_jax.learners.baselines.sac import SACConfig

__all__ = ["A2CConfig", "ConfigError", "PGConfig", "PPOConfig", "SACConfig", "a2c", "pg", "ppo", "sac"]
