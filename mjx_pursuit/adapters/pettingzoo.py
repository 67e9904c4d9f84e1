"""The env as a PettingZoo `ParallelEnv` (install with `pip install "mjx-pursuit[pettingzoo]"`),
for trainers that speak PettingZoo (BenchMARL, TorchRL, RLlib).

    from mjx_pursuit.adapters.pettingzoo import parallel_env
    env = parallel_env(render_mode="rgb_array")
    obs, infos = env.reset(seed=0)
    while env.agents:
        obs, rewards, terminations, truncations, infos = env.step({a: 4 for a in env.agents})
    frame = env.render()                               # [H, W, 3] uint8

One env, not batched, on numpy arrays; each step is one compiled call of the JAX env.
Agents `agent_0 ... agent_{N-1}` share the team reward. An episode terminates at a capture
(or a collision, with `collision_terminal`) and is truncated at `max_steps`; either way
every agent leaves together. `env.state()` is the centralised critic's input.
"""

from __future__ import annotations

import gymnasium
import jax
import numpy as np
from pettingzoo import ParallelEnv

from mjx_pursuit.api import make
from mjx_pursuit.env.pursuit import PursuitEnv


class PursuitParallelEnv(ParallelEnv):
    """A `PursuitEnv` behind PettingZoo's `ParallelEnv` API (module docstring)."""

    metadata = {"name": "mjx_pursuit_v0", "render_modes": ["rgb_array"], "render_fps": 10, "is_parallelizable": True}

    def __init__(self, env: PursuitEnv, render_mode: str | None = None, width: int = 480, height: int = 480):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.env, self.render_mode, self.size = env, render_mode, (width, height)
        self.possible_agents = [f"agent_{i}" for i in range(env.n_agents)]
        self.agents: list[str] = []
        self.state_space = gymnasium.spaces.Box(-np.inf, np.inf, (env.state_size,), np.float32)
        self.observation_spaces = {a: gymnasium.spaces.Box(-np.inf, np.inf, (env.obs_size,), np.float32)
                                   for a in self.possible_agents}
        self.action_spaces = {a: gymnasium.spaces.Discrete(env.n_actions) for a in self.possible_agents}
        self._reset, self._step = jax.jit(env.reset), jax.jit(env.step)
        self._key = jax.random.PRNGKey(np.random.SeedSequence().entropy % 2**31)
        self._state = None

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Discrete:
        return self.action_spaces[agent]

    def _observations(self) -> dict[str, np.ndarray]:
        obs = np.asarray(self._state.obs)
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, key = jax.random.split(self._key)
        self._state = self._reset(key)
        self.agents = list(self.possible_agents)
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]):
        if not self.agents:
            raise RuntimeError("step() after the episode ended; call reset()")
        a = np.array([actions[agent] for agent in self.agents], np.int32)
        self._state = self._step(self._state, a)
        s, info = self._state, self._state.info
        done, captured = bool(s.done), bool(info.captured)
        truncated = done and int(s.t) >= self.env.config.max_steps and not captured
        terminated = done and not truncated
        agents = self.agents
        rewards = {agent: float(s.reward) for agent in agents}
        step_info = {"captured": captured, "collisions": int(info.collisions)}
        if done:
            step_info |= {"episode_return": float(info.episode_return), "episode_length": int(info.episode_length)}
            self.agents = []
        return (self._observations(), rewards, {agent: terminated for agent in agents},
                {agent: truncated for agent in agents}, {agent: dict(step_info) for agent in agents})

    def state(self) -> np.ndarray:
        return np.asarray(self._state.global_state)

    def render(self) -> np.ndarray | None:
        """The current frame from the scene's `top` camera, [height, width, 3] uint8."""
        if self.render_mode is None or self._state is None:
            return None
        from mjx_pursuit.render.record import Episode, body_colours
        from mjx_pursuit.render.video import render_episode

        s = jax.device_get(self._state)
        frame = Episode(index=0, pos=np.asarray(s.pos)[None], vel=np.asarray(s.vel)[None],
                        obstacles=np.asarray(s.obstacles), captured=np.asarray([s.info.captured]),
                        collisions=np.asarray([s.info.collisions]),
                        episode_collisions=np.asarray([s.episode_collisions]),
                        reward=np.asarray([s.reward]), colours=body_colours(self.env),
                        capture_radius=float(self.env.config.capture_radius), max_steps=int(self.env.config.max_steps))
        return render_episode(self.env, frame, *self.size)[-1]

    def close(self):
        pass


def parallel_env(scene: str | None = None, render_mode: str | None = None, **overrides) -> PursuitParallelEnv:
    """The env on `scene` (None: the default scene), EnvConfig fields overridden by
    keyword, as a PettingZoo `ParallelEnv` (PettingZoo's module convention)."""
    return PursuitParallelEnv(make("pursuit", scene=scene, **overrides), render_mode=render_mode)
