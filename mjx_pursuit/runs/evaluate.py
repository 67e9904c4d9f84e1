"""Evaluate a policy on held-out episodes: success, episode length, reward, collisions.

A policy is any function `(states: EnvState [B], key) -> actions [B, N] int32`. Each of
the B envs runs exactly one episode (T_max steps cover the longest; what happens after
an env's first `done` is ignored, so no env is reset), and B episodes cost one compiled
scan.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_pursuit.env import apf
from mjx_pursuit.env.pursuit import EnvState, PursuitEnv

Policy = Callable[[EnvState, jax.Array], jax.Array]

# Keys for evaluation come from this stream, training keys never do (see runs/train).
EVAL_SEED_OFFSET = 1_000_003


def apf_policy(env: PursuitEnv) -> Policy:
    expert = jax.vmap(env.expert_action)
    return lambda states, key: expert(states)


def chase_policy(env: PursuitEnv) -> Policy:
    """Each pursuer accelerates straight at the evader, blind to obstacles and the other
    pursuers: a yardstick for how much of the task is plain pursuit."""
    n = env.n_agents

    def act(states, key):
        toward = states.pos[:, n:n + 1] - states.pos[:, :n]  # [B, N, 2]
        return apf.force_to_action(toward, 0.0)

    return act


def random_policy(env: PursuitEnv) -> Policy:
    def act(states, key):
        batch = states.t.shape[0]
        return jax.random.randint(key, (batch, env.n_agents), 0, env.n_actions, dtype=jnp.int32)

    return act


def episode_stats(env: PursuitEnv, policy: Policy, keys: jax.Array) -> dict[str, jax.Array]:
    """Run one episode per key [B]; returns per-episode arrays [B]: success (bool, the
    evader surrounded), length (int), reward (return), collisions (pursuer-steps in
    collision), near (bool: every pursuer within d_c at some step, the looser rule)."""
    k_act = jax.random.split(keys[0])[1]
    states = jax.vmap(env.reset)(keys)
    batch = keys.shape[0]
    zeros_f, zeros_i = jnp.zeros(batch, jnp.float32), jnp.zeros(batch, jnp.int32)
    init = (states, jnp.zeros(batch, bool), zeros_i.astype(bool), zeros_i, zeros_f, zeros_i, zeros_i.astype(bool))

    def body(carry, k):
        states, finished, success, length, ret, coll, near = carry
        states = jax.vmap(lambda s, a: env.step(s, a, auto_reset=False))(states, policy(states, k))
        first = states.done & ~finished
        info = states.info
        success = jnp.where(first, info.captured, success)
        length = jnp.where(first, info.episode_length, length)
        ret = jnp.where(first, info.episode_return, ret)
        coll = jnp.where(first, info.episode_collisions, coll)
        near = jnp.where(first, info.episode_near, near)
        return (states, finished | states.done, success, length, ret, coll, near), None

    step_keys = jax.random.split(k_act, env.config.max_steps)
    (_, finished, success, length, ret, coll, near), _ = jax.lax.scan(body, init, step_keys)
    return {"success": success, "length": length, "reward": ret, "collisions": coll, "near": near,
            "finished": finished}


def summarize(stats: dict[str, np.ndarray]) -> dict:
    """Mean and std of each metric over episodes, the evaluation JSON's layout."""
    out = {}
    for name, key in [("success_rate", "success"), ("episode_length", "length"),
                      ("reward", "reward"), ("collisions_per_episode", "collisions"),
                      ("near_rate", "near")]:
        x = np.asarray(stats[key], np.float64)
        out[name] = {"mean": float(x.mean()), "std": float(x.std())}
    out["episodes"] = int(np.asarray(stats["success"]).shape[0])
    return out


def evaluate(env: PursuitEnv, policy: Policy, episodes: int = 1000, seed: int = 0,
             batch: int = 1000) -> dict:
    """Evaluate `policy` on `episodes` episodes drawn from the evaluation key stream of
    `seed`. Returns the summary dict with `wall_s` (compile included)."""
    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.PRNGKey(seed + EVAL_SEED_OFFSET), episodes)
    run = jax.jit(lambda k: episode_stats(env, policy, k))
    parts = [jax.device_get(run(keys[i:i + batch])) for i in range(0, episodes, batch)]
    stats = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if not stats["finished"].all():  # cannot happen: every episode ends by T_max
        raise RuntimeError("some evaluation episodes did not finish within max_steps")
    out = summarize(stats)
    out["wall_s"] = time.perf_counter() - t0
    return out
