"""Random tabular MDPs of Precup, Sutton & Singh (2000), "Eligibility traces for
off-policy policy evaluation", as used in the paper's "Empirical Comparison with
Q-Estimators".

Precup et al.: "two actions were available, each leading to four randomly
chosen next states with random probabilities"; rewards are uniform in [0, 1].
They do not say how the terminal state is reached. Here (see `generate_mdp`):

- the successors of each (s, a) are `num_successors` DISTINCT states drawn
  uniformly among the S non-terminal states AND the terminal state, with
  probabilities U(0, 1) normalised to sum to one;
- on top of that every (s, a) ends the episode with probability
  `termination_prob` (default 0.1), so every state reaches the terminal, the
  episode ends with probability 1 under any policy, and its length is bounded
  by a geometric law: P(length > n) <= (1 - termination_prob)^n, mean <= 10.

So `P[s, a, terminal] = termination_prob + (1 - termination_prob) q` where `q`
is the random probability of the terminal if it was drawn as a successor (else
0). The terminal state has index `S` (the last) and is absorbing.

Arrays (S non-terminal states, A actions):
  transitions  P [S+1, A, S+1]: P[s, a, s'] = Pr(s' | s, a); row S absorbing.
  rewards      R [S, A]: the (deterministic) reward of taking a in s, U[0, 1].
  policies     [S, A]: action probabilities in the non-terminal states.
  Q            [S, A]: action values of the non-terminal states.

Everything is a pure function of a PRNG key; `generate_mdp` and
`sample_episode` vmap over keys (and over MDPs).
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

from ris_jax.envs import spaces
from ris_jax.envs.core import Environment


@struct.dataclass
class TabularMDP:
    """A finite episodic MDP with one absorbing terminal state (the last index).

    Attributes:
      transitions: float32 [S+1, A, S+1], rows sum to one; row S (the terminal)
        returns to S with probability one.
      rewards: float32 [S, A], reward of each non-terminal (state, action).
    """

    transitions: jax.Array
    rewards: jax.Array

    @property
    def num_states(self) -> int:
        """S, the number of non-terminal states."""
        return self.rewards.shape[-2]

    @property
    def num_actions(self) -> int:
        return self.rewards.shape[-1]

    @property
    def terminal_state(self) -> int:
        """Index of the terminal state (= S)."""
        return self.num_states


@struct.dataclass
class Episode:
    """One episode padded to `max_len` steps; step t is (s_t, a_t, r_t, s_{t+1}).

    Attributes:
      states: int32 [T], s_t (the terminal index S on padded steps).
      actions: int32 [T], a_t (0 on padded steps).
      rewards: float32 [T], r_t = R[s_t, a_t] (0 on padded steps).
      next_states: int32 [T], s_{t+1} (S on padded steps).
      mask: bool [T], True on the `length` real steps, which come first.
      length: int32 [], number of real steps.
      terminated: bool [], the terminal was reached within `max_len` steps
        (False: the episode was truncated at `max_len`).
    """

    states: jax.Array
    actions: jax.Array
    rewards: jax.Array
    next_states: jax.Array
    mask: jax.Array
    length: jax.Array
    terminated: jax.Array


def _check_positive_int(name: str, value: Any, minimum: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}; got {value!r}")


def generate_mdp(
    key: chex.PRNGKey,
    num_states: int = 100,
    num_actions: int = 2,
    num_successors: int = 4,
    termination_prob: float = 0.1,
) -> TabularMDP:
    """Draws a random MDP (Precup, Sutton & Singh 2000, Section 5 set-up).

    Args:
      key: PRNG key (vmap over keys for many MDPs).
      num_states: S, non-terminal states (static).
      num_actions: A (static).
      num_successors: distinct next states of each (s, a), drawn uniformly
        among the S + 1 states (terminal included), in [1, S + 1] (static);
        their probabilities are U(0.001, 1) normalised (never exactly 0).
      termination_prob: extra probability of going to the terminal from any
        (s, a), in (0, 1] (static): guarantees termination, see module doc.
    Returns:
      `TabularMDP` with transitions [S+1, A, S+1] and rewards [S, A] ~ U[0, 1].
    Raises:
      ValueError: a size or `termination_prob` out of range.
    """
    _check_positive_int("num_states", num_states)
    _check_positive_int("num_actions", num_actions)
    _check_positive_int("num_successors", num_successors)
    if num_successors > num_states + 1:
        raise ValueError(f"num_successors must be in [1, num_states + 1 = {num_states + 1}]; got {num_successors}")
    if not isinstance(termination_prob, (int, float)) or not 0.0 < termination_prob <= 1.0:
        raise ValueError(f"termination_prob must be a float in (0, 1]; got {termination_prob!r}")

    key_succ, key_prob, key_reward = jax.random.split(key, 3)
    num_all = num_states + 1
    # top_k of i.i.d. uniforms is a uniformly random subset of distinct states.
    _, successors = jax.lax.top_k(jax.random.uniform(key_succ, (num_states, num_actions, num_all)), num_successors)
    weights = jax.random.uniform(key_prob, (num_states, num_actions, num_successors), minval=1e-3, maxval=1.0)
    weights = weights / jnp.sum(weights, axis=-1, keepdims=True)
    successor_probs = jnp.sum(jax.nn.one_hot(successors, num_all, dtype=jnp.float32) * weights[..., None], axis=-2)
    terminal = jax.nn.one_hot(num_states, num_all, dtype=jnp.float32)
    nonterminal_rows = (1.0 - termination_prob) * successor_probs + termination_prob * terminal
    terminal_row = jnp.broadcast_to(terminal, (1, num_actions, num_all))
    transitions = jnp.concatenate([nonterminal_rows, terminal_row], axis=0)
    rewards = jax.random.uniform(key_reward, (num_states, num_actions))
    return TabularMDP(transitions=transitions, rewards=rewards)


def _check_policy(name: str, probs: jax.Array, mdp: TabularMDP) -> None:
    expected = (mdp.num_states, mdp.num_actions)
    if probs.shape[-2:] != expected:
        raise ValueError(f"{name} must have shape [S, A] = {list(expected)}; got {list(probs.shape)}")


def _inverse_cdf(probs: jax.Array, uniform: jax.Array) -> jax.Array:
    """The outcome i with cdf[i-1] <= u * total < cdf[i]: a draw from `probs` [n] (int32).

    Scaling u by the total keeps float rounding of the cumulative sum from
    producing an outcome past the last one; outcomes of probability 0 are
    never returned (their cdf step is empty).
    """
    cdf = jnp.cumsum(probs)
    index = jnp.searchsorted(cdf, uniform * cdf[-1], side="right")
    return jnp.minimum(index, probs.shape[0] - 1).astype(jnp.int32)


def sample_episode(
    key: chex.PRNGKey,
    mdp: TabularMDP,
    behaviour_probs: jax.Array,
    start_state: jax.Array | int,
    max_len: int,
) -> Episode:
    """Runs the behaviour policy from `start_state` for at most `max_len` steps.

    Args:
      key: PRNG key.
      mdp: the MDP (one, not a batch: vmap for batches).
      behaviour_probs: float [S, A], b(a|s) in the non-terminal states.
      start_state: int scalar in [0, S), the first state (may be traced).
      max_len: static int >= 1, padded length T. An episode still running at
        `max_len` is truncated (`terminated` False).
    Returns:
      `Episode` with arrays of length `max_len`.
    """
    _check_positive_int("max_len", max_len)
    _check_policy("behaviour_probs", behaviour_probs, mdp)
    chex.assert_rank([mdp.transitions, mdp.rewards, behaviour_probs], [3, 2, 2])
    terminal = mdp.terminal_state

    def step(carry, uniforms):
        state, done = carry
        safe_state = jnp.minimum(state, terminal - 1)
        action = _inverse_cdf(behaviour_probs[safe_state], uniforms[0])
        next_state = _inverse_cdf(mdp.transitions[safe_state, action], uniforms[1])
        valid = ~done
        out = (
            jnp.where(valid, state, terminal),
            jnp.where(valid, action, 0),
            jnp.where(valid, mdp.rewards[safe_state, action], 0.0),
            jnp.where(valid, next_state, terminal),
            valid,
        )
        next_carry = (jnp.where(valid, next_state, terminal), done | (next_state == terminal))
        return next_carry, out

    start = jnp.asarray(start_state, jnp.int32)
    # Two uniforms per step, drawn at once: far cheaper than a categorical
    # (one Gumbel per outcome) over the S + 1 next states.
    uniforms = jax.random.uniform(key, (max_len, 2), dtype=mdp.transitions.dtype)
    (_, done), (states, actions, rewards, next_states, mask) = jax.lax.scan(step, (start, jnp.asarray(False)), uniforms)
    return Episode(
        states=states,
        actions=actions,
        rewards=rewards.astype(jnp.float32),
        next_states=next_states,
        mask=mask,
        length=jnp.sum(mask).astype(jnp.int32),
        terminated=done,
    )


def exact_v(mdp: TabularMDP, target_probs: jax.Array, gamma: float | jax.Array) -> jax.Array:
    """V^pi [S] by the linear solve (I - gamma P_pi) V = r_pi (terminal value 0).

    The system is non-singular for gamma <= 1 because every non-terminal
    state reaches the terminal (`termination_prob` > 0).
    """
    _check_policy("target_probs", target_probs, mdp)
    num_states = mdp.num_states
    p_pi = jnp.einsum("sa,sat->st", target_probs, mdp.transitions[:num_states, :, :num_states])
    r_pi = jnp.sum(target_probs * mdp.rewards, axis=-1)
    return jnp.linalg.solve(jnp.eye(num_states) - gamma * p_pi, r_pi)


def exact_q(mdp: TabularMDP, target_probs: jax.Array, gamma: float | jax.Array) -> jax.Array:
    """Q^pi [S, A] = R + gamma sum_s' P(s'|s,a) V^pi(s'), V^pi from `exact_v`.

    Args:
      mdp: the MDP.
      target_probs: float [S, A], pi(a|s).
      gamma: discount in [0, 1].
    Returns:
      float32 [S, A], the action values of the non-terminal states.
    """
    v = exact_v(mdp, target_probs, gamma)
    num_states = mdp.num_states
    return mdp.rewards + gamma * jnp.einsum("sat,t->sa", mdp.transitions[:num_states, :, :num_states], v)


def policy_from_first_action_prob(num_states: int, first_action_prob: float) -> jax.Array:
    """The two-action policy of Precup et al.: a_0 w.p. p, a_1 w.p. 1 - p, in every state: [S, 2]."""
    if not 0.0 <= first_action_prob <= 1.0:
        raise ValueError(f"first_action_prob must be in [0, 1]; got {first_action_prob!r}")
    row = jnp.asarray([first_action_prob, 1.0 - first_action_prob], jnp.float32)
    return jnp.broadcast_to(row, (num_states, 2))


# --- The same MDP behind the common environment API (`envs.make("RandomMDP")`).


@struct.dataclass
class RandomMDPParams:
    """Parameters of `RandomMDP`: the MDP itself and the time limit."""

    mdp: TabularMDP
    max_steps_in_episode: int = struct.field(pytree_node=False, default=1000)


@struct.dataclass
class RandomMDPState:
    state: jax.Array  # int32 [], current state index (S = terminal)
    time: jax.Array  # int32 []


class RandomMDP(Environment):
    """A `TabularMDP` as an `envs.core.Environment`.

    Observations are one-hot float32 [S+1] of the state index; `reset` starts
    in a uniformly random non-terminal state; `terminated` when the terminal
    is entered (stepping on from it stays there with reward 0). The default params hold `generate_mdp(PRNGKey(0))` (100
    states, 2 actions); pass `mdp=generate_mdp(...)` to `envs.make` for others.
    Out-of-range actions are clipped to [0, A). The constructor takes the
    static params field (`max_steps_in_episode`), as `envs.make` requires.
    """

    name = "RandomMDP"

    def __init__(self, max_steps_in_episode: int = 1000):
        _check_positive_int("max_steps_in_episode", max_steps_in_episode)
        self._max_steps = max_steps_in_episode
        self._default_params = None

    @property
    def default_params(self) -> RandomMDPParams:
        if self._default_params is None:  # generated once per environment object
            mdp = jax.jit(generate_mdp)(jax.random.PRNGKey(0))
            self._default_params = RandomMDPParams(mdp=mdp, max_steps_in_episode=self._max_steps)
        return self._default_params

    def reset_env(self, key, params):
        state = jax.random.randint(key, (), 0, params.mdp.num_states, dtype=jnp.int32)
        return self._obs(state, params), RandomMDPState(state=state, time=jnp.zeros((), jnp.int32))

    def step_env(self, key, state, action, params):
        mdp = params.mdp
        at_terminal = state.state == mdp.terminal_state
        s = jnp.minimum(state.state, mdp.num_states - 1)
        a = jnp.clip(action, 0, mdp.num_actions - 1)
        sampled = jax.random.categorical(key, jnp.log(mdp.transitions[s, a])).astype(jnp.int32)
        # The terminal is absorbing with reward 0 if stepped without a reset.
        next_state = jnp.where(at_terminal, mdp.terminal_state, sampled)
        reward = jnp.where(at_terminal, 0.0, mdp.rewards[s, a])
        terminated = next_state == mdp.terminal_state
        return self._obs(next_state, params), state.replace(state=next_state), reward, terminated, {}

    def _obs(self, state: jax.Array, params: RandomMDPParams) -> jax.Array:
        return jax.nn.one_hot(state, params.mdp.num_states + 1, dtype=jnp.float32)

    def observation_space(self, params):
        return spaces.Box(0.0, 1.0, (params.mdp.num_states + 1,), jnp.float32)

    def action_space(self, params):
        return spaces.Discrete(params.mdp.num_actions)

    def check_params(self, params) -> None:
        super().check_params(params)
        transitions = params.mdp.transitions
        if transitions.ndim != 3 or transitions.shape[0] != transitions.shape[2]:
            raise ValueError(f"RandomMDP: mdp.transitions must be [S+1, A, S+1]; got {transitions.shape}")


__all__ = [
    "Episode",
    "RandomMDP",
    "RandomMDPParams",
    "RandomMDPState",
    "TabularMDP",
    "exact_q",
    "exact_v",
    "generate_mdp",
    "policy_from_first_action_prob",
    "sample_episode",
]
