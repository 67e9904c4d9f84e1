"""Evaluate a policy on held-out episodes: success, episode length, reward, collisions.

A policy is any function `(states: EnvState [B], key) -> actions [B, N] int32`. Each of
the B envs runs exactly one episode (T_max steps of `env.step`, which never resets, cover
the longest; what happens after an env's first `done` is ignored), and B episodes cost
one compiled scan.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from mjx_pursuit import catalog
from mjx_pursuit.env import apf
from mjx_pursuit.env.pursuit import EnvState, PursuitEnv
from mjx_pursuit.learning.rollout import policy_act, unroll
from mjx_pursuit.runs import resources

Policy = Callable[[EnvState, jax.Array], jax.Array]

EVAL_SEED_OFFSET = 1_000_003
"""Evaluation keys come from seed + this stream; training keys never do."""
FINAL_EVAL_OFFSET = 7919
"""A run's final evaluation adds this to its seed, so it plays episodes that no
evaluation during training played."""


def evaluation_keys(seed: int, episodes: int) -> jax.Array:
    """The reset keys [episodes] of the evaluation episodes of `seed`."""
    return jax.random.split(jax.random.PRNGKey(seed + EVAL_SEED_OFFSET), episodes)


def apf_policy(env: PursuitEnv) -> Policy:
    expert = jax.vmap(env.expert_action)
    return lambda states, key: expert(states)


def apf_slots_policy(env: PursuitEnv) -> Policy:
    """The improved APF: angular slots about the evader and a vortex round obstacles
    (`PursuitEnv.slot_expert_action`)."""
    expert = jax.vmap(env.slot_expert_action)
    return lambda states, key: expert(states)


def chase_policy(env: PursuitEnv) -> Policy:
    """Each pursuer accelerates straight at its target (the nearest uncaptured evader),
    blind to obstacles and the other pursuers: a yardstick for how much of the task is
    plain pursuit."""
    n = env.n_agents
    targets = jax.vmap(env.targets)

    def act(states, key):
        toward = targets(states.pos, states.captured) - states.pos[:, :n]  # [B, N, 2]
        return apf.force_to_action(toward, 0.0)

    return act


def random_policy(env: PursuitEnv) -> Policy:
    def act(states, key):
        batch = states.t.shape[0]
        return jax.random.randint(key, (batch, env.n_agents), 0, env.n_actions, dtype=jnp.int32)

    return act


def _outcome(before: EnvState, a, after: EnvState) -> dict[str, jax.Array]:
    info = after.info
    return {"done": after.done, "success": info.captured, "length": info.episode_length,
            "reward": info.episode_return, "collisions": info.episode_collisions, "near": info.episode_near,
            "captures": info.evaders_captured}


RULES = {"apf": apf_policy, "apf_slots": apf_slots_policy, "random": random_policy, "chase": chase_policy}
"""The scripted policies by name: (env) -> policy."""
assert tuple(RULES) == catalog.RULES


def unroll_episodes(env: PursuitEnv, policy: Policy, keys: jax.Array, record):
    """One episode per reset key [B]: `unroll` of T_max steps of `env.step` (no reset)
    from the starts of `keys`, the policy's keys drawn from `keys[0]`. Returns the starts
    [B] and the stacked records [T_max, B, ...]. Evaluation and rendering both play their
    episodes through it, so the same keys give them the same episodes."""
    k_act = jax.random.split(keys[0])[1]
    start = jax.vmap(env.reset)(keys)
    _, out = unroll(jax.vmap(env.step), policy_act(policy), start,
                    jax.random.split(k_act, env.config.max_steps), record)
    return start, out


def compile_with_policy(fn, policy: Policy):
    """jit of keys -> fn(policy, keys). A policy that is a pytree (a trained network's
    greedy policy, a `jax.tree_util.Partial` over its parameters) goes in as an argument,
    so its parameters are not constants of the program: every checkpoint of a network and
    scene runs the same program, which the persistent compilation cache then holds once.
    Any other policy (the rules, a plain function) is closed over."""
    if isinstance(policy, Partial):
        run = jax.jit(fn)
        return lambda keys: run(policy, keys)
    return jax.jit(lambda keys: fn(policy, keys))


def episode_stats(env: PursuitEnv, policy: Policy, keys: jax.Array) -> dict[str, jax.Array]:
    """Run one episode per key [B]; returns per-episode arrays [B]: success (bool, the
    evaders captured), length (int), reward (return), collisions (pursuer-steps in
    collision), near (bool: enough pursuers within d_c at some step, the looser rule),
    captures (evaders captured), and the counts each episode played (pursuers, evaders,
    obstacles: the scene's, or in a scene family that episode's draw).
    A reduction over `unroll`: each env's outcome is read at its first done."""
    start, out = unroll_episodes(env, policy, keys, _outcome)
    done = out.pop("done")  # [T, B]
    first = jnp.argmax(done, axis=0)  # [B], 0 where never done
    stats = {k: jnp.take_along_axis(v, first[None], axis=0)[0] for k, v in out.items()}
    n = env.n_agents
    counts = {"pursuers": start.body_on[:, :n].sum(-1), "evaders": start.body_on[:, n:].sum(-1),
              "obstacles": (start.obstacles[..., 2] > 0).sum(-1)}
    return stats | counts | {"finished": done.any(axis=0)}


def summarize(stats: dict[str, np.ndarray]) -> dict:
    """Mean and std of each metric over episodes, the evaluation JSON's layout."""
    out = {}
    for name, key in [("success_rate", "success"), ("episode_length", "length"),
                      ("reward", "reward"), ("collisions_per_episode", "collisions"),
                      ("near_rate", "near"), ("evaders_captured", "captures")]:
        x = np.asarray(stats[key], np.float64)
        out[name] = {"mean": float(x.mean()), "std": float(x.std())}
    out["episodes"] = int(np.asarray(stats["success"]).shape[0])
    by_count = {}
    for kind in ("pursuers", "evaders", "obstacles"):  # a scene family: success per count played
        values = np.asarray(stats.get(kind, []))
        if len(np.unique(values)) > 1:
            success = np.asarray(stats["success"], np.float64)
            by_count[kind] = {str(int(c)): {"success_rate": float(success[values == c].mean()),
                                            "episodes": int((values == c).sum())} for c in np.unique(values)}
    if by_count:
        out["success_by_count"] = by_count
    return out


EVAL_BATCH = 1000
"""`evaluate` plays its episodes this many at a time."""


def evaluate(env: PursuitEnv, policy: Policy, episodes: int = 1000, seed: int = 0,
             batch: int = EVAL_BATCH) -> dict:
    """Evaluate `policy` on `episodes` episodes drawn from the evaluation key stream of
    `seed`. Returns the summary dict with `wall_s` (compile included). Refuses, with
    ResourceError, more episodes than this machine can hold (`resources.check_eval`)."""
    resources.check_eval(env, episodes, batch)
    t0 = time.perf_counter()
    keys = evaluation_keys(seed, episodes)
    run = compile_with_policy(lambda p, k: episode_stats(env, p, k), policy)
    parts = [jax.device_get(run(keys[i:i + batch])) for i in range(0, episodes, batch)]
    stats = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if not stats["finished"].all():  # cannot happen: every episode ends by T_max
        raise RuntimeError("some evaluation episodes did not finish within max_steps")
    out = summarize(stats)
    out["wall_s"] = time.perf_counter() - t0
    return out
