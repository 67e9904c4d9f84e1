"""Recording episodes: `rollout_states` runs a policy in the batched JAX env (one episode
per env, one compiled `unroll` of `env.step`) and brings every frame back to the host as an
`Episode` of numpy arrays.
"""

from __future__ import annotations

import dataclasses

import jax
import mujoco
import numpy as np

from mjx_pursuit.env.pursuit import EnvState, PursuitEnv
from mjx_pursuit.runs.evaluate import Policy, compile_with_policy, evaluation_keys, unroll_episodes


@dataclasses.dataclass(frozen=True)
class Episode:
    """One recorded episode on the host. Frame 0 is the reset, frame t the state after
    step t, the last frame (t = T, the episode length) the state the episode ended in.
    Bodies are pursuers in order, then the evaders."""

    index: int  # k: the k-th episode of the seed's evaluation stream
    pos: np.ndarray  # [T + 1, N + K, 2] float32
    vel: np.ndarray  # [T + 1, N + K, 2] float32
    obstacles: np.ndarray  # [M, 3] float32: x, y, radius
    captured: np.ndarray  # [T + 1] bool: every evader is captured at frame t
    collisions: np.ndarray  # [T + 1] int32: pursuers in collision at frame t
    episode_collisions: np.ndarray  # [T + 1] int32: running total (pursuer-steps)
    reward: np.ndarray  # [T + 1] float32: team reward of the step into frame t (0 at t = 0)
    colours: np.ndarray  # [N + K, 4] float32: rgba of the geoms named like the bodies
    capture_radius: float
    max_steps: int

    @property
    def length(self) -> int:
        return len(self.pos) - 1

    @property
    def success(self) -> bool:
        return bool(self.captured[-1])

    @property
    def episode_return(self) -> float:
        return float(self.reward.sum())


def body_colours(env: PursuitEnv) -> np.ndarray:
    """rgba [N + K, 4] of the geoms named like the bodies (pursuer{i}, the evaders)."""
    ids = [mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in env.layout.body_names]
    return env.mj_model.geom_rgba[ids].astype(np.float32)


def _frame(before: EnvState, a, after: EnvState) -> dict[str, jax.Array]:
    info = after.info
    return {"pos": after.pos, "vel": after.vel, "done": after.done, "captured": info.captured,
            "collisions": info.collisions, "episode_collisions": info.episode_collisions, "reward": after.reward}


def rollout_states(env: PursuitEnv, policy: Policy, seed: int = 0, episodes: int = 1) -> list[Episode]:
    """Run `episodes` episodes of `policy` (batched, one compiled scan) and record them.

    Episode k starts from reset key k of the evaluation stream of `seed`, the keys that
    `evaluate.evaluate(env, policy, episodes, seed)` uses, so every policy given the same
    seed plays the same starts and obstacles. Each env is recorded up to its first done;
    the terminal frame is the state the episode ended in.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    keys = evaluation_keys(seed, episodes)
    start, traj = jax.device_get(compile_with_policy(lambda p, k: unroll_episodes(env, p, k, _frame), policy)(keys))
    done = np.asarray(traj["done"])  # [T_max, B]
    colours = body_colours(env)
    out = []
    for b in range(episodes):
        ends = np.flatnonzero(done[:, b])
        if len(ends) == 0:  # cannot happen: every episode ends by T_max
            raise RuntimeError(f"episode {b} did not end within max_steps")
        steps = ends[0] + 1

        def frames(name, first, dtype, b=b, steps=steps):
            return np.concatenate([np.asarray(first)[None], traj[name][:steps, b]]).astype(dtype)

        out.append(Episode(
            index=b,
            pos=frames("pos", start.pos[b], np.float32),
            vel=frames("vel", start.vel[b], np.float32),
            obstacles=np.asarray(start.obstacles[b], np.float32),
            captured=frames("captured", False, bool),
            collisions=frames("collisions", 0, np.int32),
            episode_collisions=frames("episode_collisions", 0, np.int32),
            reward=frames("reward", 0.0, np.float32),
            colours=colours,
            capture_radius=float(env.config.capture_radius),
            max_steps=int(env.config.max_steps),
        ))
    return out
