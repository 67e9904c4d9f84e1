"""The env as a JaxMARL `MultiAgentEnv` (install with `pip install "mjx-pursuit[jaxmarl]"`).

    from mjx_pursuit.adapters.jaxmarl import make_env
    env = make_env()                                   # the default scene
    obs, state = env.reset(key)                        # obs: {"agent_0": [O], ..., "world_state": [N, S]}
    obs, state, rewards, dones, infos = env.step(key, state, {a: action for a in env.agents})

One env, jit-able and vmap-able like JaxMARL's own. Agents are `agent_0 ... agent_{N-1}`
(the pursuers in order), each with a `Discrete(9)` action space; an agent's action may be
a scalar or of shape (1,), as JaxMARL's baselines send it. The team reward goes to
every agent; `dones["__all__"]` ends the episode for all, and JaxMARL's `step` resets it.
`obs["world_state"]` is the centralised critic's input, the global state repeated per
agent ([N, S]), in the place JaxMARL's MAPPO world-state wrappers put theirs. `infos`
holds per-agent arrays [N] of the step's capture and collisions and the episode's totals.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxmarl.environments.multi_agent_env import MultiAgentEnv
from jaxmarl.environments.spaces import Box, Discrete

from mjx_pursuit.api import make
from mjx_pursuit.env.pursuit import EnvState, PursuitEnv


def _one_action(action, agent: str) -> jax.Array:
    """One agent's discrete action as a scalar: JaxMARL's baselines send each agent's
    action with shape (1,) (their unbatchify), others a scalar; the MPE envs take both."""
    a = jnp.asarray(action)
    if a.size != 1:
        raise ValueError(f"the action of {agent} must be one discrete action (shape () or (1,)), got shape {a.shape}")
    return a.reshape(())


class PursuitMAE(MultiAgentEnv):
    """A `PursuitEnv` behind JaxMARL's `MultiAgentEnv` API (module docstring)."""

    def __init__(self, env: PursuitEnv):
        super().__init__(num_agents=env.n_agents)
        self.env = env
        self.agents = [f"agent_{i}" for i in range(env.n_agents)]
        self.observation_spaces = {a: Box(-jnp.inf, jnp.inf, (env.obs_size,)) for a in self.agents}
        self.action_spaces = {a: Discrete(env.n_actions) for a in self.agents}
        self.world_state_size = env.state_size

    def get_obs(self, state: EnvState) -> dict[str, jax.Array]:
        obs = {a: state.obs[i] for i, a in enumerate(self.agents)}
        obs["world_state"] = jnp.broadcast_to(state.global_state, (self.num_agents, self.world_state_size))
        return obs

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key: jax.Array) -> tuple[dict[str, jax.Array], EnvState]:
        state = self.env.reset(key)
        return self.get_obs(state), state

    def step_env(self, key: jax.Array, state: EnvState, actions: dict[str, jax.Array]):
        """The env's own `step` (no reset): its randomness comes from the state's key."""
        a = jnp.stack([_one_action(actions[agent], agent) for agent in self.agents]).astype(jnp.int32)
        nxt = self.env.step(state, a)
        rewards = {agent: nxt.reward for agent in self.agents}
        dones = {agent: nxt.done for agent in self.agents} | {"__all__": nxt.done}
        n = self.num_agents
        infos = {"captured": jnp.full(n, nxt.info.captured), "collisions": jnp.full(n, nxt.info.collisions),
                 "episode_return": jnp.full(n, nxt.info.episode_return),
                 "episode_length": jnp.full(n, nxt.info.episode_length)}
        return self.get_obs(nxt), nxt, rewards, dones, infos

    def get_avail_actions(self, state: EnvState) -> dict[str, jax.Array]:
        return {a: jnp.ones(self.env.n_actions, bool) for a in self.agents}

    @property
    def name(self) -> str:
        return "mjx_pursuit"

    @property
    def agent_classes(self) -> dict:
        return {"pursuer": self.agents}


def make_env(scene: str | None = None, **overrides) -> PursuitMAE:
    """The env on `scene` (None: the default scene), EnvConfig fields overridden by
    keyword, as a JaxMARL `MultiAgentEnv`."""
    return PursuitMAE(make("pursuit", scene=scene, **overrides))
