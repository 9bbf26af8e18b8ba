import jax
import jax.numpy as jnp
import numpy as np

import ris_jax
from ris_jax.learners.config import TrainConfig
from ris_jax.learners.train import make_train

print(ris_jax.__file__)
config = TrainConfig(algo="ris-off-pnac", total_steps=50_000, num_envs=16)
train = jax.jit(jax.vmap(make_train(config)))
keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(3))
betas = jnp.array([0.0, 0.5, 1.0])
state, m = train(keys, betas)
g = [x for x in jax.tree.leaves(state.actor_opt_state) if x.ndim == 3 and x.shape[-1] == 170][0]
for i in range(3):
    e = np.linalg.eigvalsh(np.asarray(g[i], np.float64))
    print(
        f"run {i}: eigenvalues of G_inv min {e[0]:.4f}  10% {np.quantile(e, 0.1):.4f}  median {np.median(e):.4f}  max {e[-1]:.4f}"
    )
