"""A learner registered from this file alone, with no edit to `runs/`: it trains through
`train()`, evaluates, loads back from its checkpoint and is a row of Table 2. The toy
learns a state-blind policy: each iteration it rolls out its current policy (logits
sampled per agent) and moves its logits toward the actions of the steps that gained
reward, so its parameters change and its greedy policy is one fixed action."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from mjx_pursuit import catalog
from mjx_pursuit.algorithms import mappo, registry
from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.pursuit import EnvState
from mjx_pursuit.learning.rollout import Act, episode_summary, rollout
from mjx_pursuit.runs.config import TrainConfig


@struct.dataclass
class ToyState:
    actor_params: dict  # {"logits": [A]}
    env_states: EnvState  # [B]
    key: jax.Array
    env_steps: jax.Array
    episodes: jax.Array


def _init_actor(env, nets, key):
    return {"logits": jnp.zeros(env.n_actions)}


def _init_state(env, cfg, key, start):
    k_env, key = jax.random.split(key)
    return ToyState(_init_actor(env, None, key), jax.vmap(env.reset)(jax.random.split(k_env, cfg.num_envs)), key,
                    jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32))


def _iteration(env, cfg):
    def update(ts, _):
        key, k_roll = jax.random.split(ts.key)

        def act(states, k):
            logits = jnp.broadcast_to(ts.actor_params["logits"], (states.t.shape[0], env.n_agents, env.n_actions))
            return Act(jax.random.categorical(k, logits).astype(jnp.int32))

        env_states, tr = rollout(env, act, ts.env_states, k_roll, cfg.rollout_steps)
        gained = (tr.reward > 0)[..., None, None] * jax.nn.one_hot(tr.action, env.n_actions)
        logits = ts.actor_params["logits"] + 0.1 * gained.mean((0, 1, 2))
        ts = ts.replace(actor_params={"logits": logits}, env_states=env_states, key=key,
                        env_steps=ts.env_steps + cfg.env_steps_per_update, episodes=ts.episodes + tr.done.sum())
        return ts, episode_summary(tr)

    def iteration(ts):
        ts, m = jax.lax.scan(update, ts, None, length=cfg.updates_per_iteration)
        return ts, jax.tree.map(jnp.mean, m) | {"episodes": m["episodes"].sum()}

    return jax.jit(iteration, donate_argnums=0)


def _greedy(nets, params):
    def policy(states, key):
        return jnp.broadcast_to(jnp.argmax(params["logits"]).astype(jnp.int32), (states.t.shape[0], nets))
    return policy


TOY = registry.Learner(
    name="toy", config_field="ppo", make_networks=lambda env, cfg: env.n_agents, init_actor=_init_actor,
    init_train_state=_init_state, make_train_iteration=_iteration, greedy_policy=_greedy)


@pytest.fixture(scope="module")
def toy():
    registry.register(TOY, {"toy": catalog.Method("toy", "none", "Toy (state-blind)")})
    yield "toy"
    registry.LEARNERS.pop("toy")
    catalog.METHODS.pop("toy")


def test_a_learner_registered_from_a_test_trains_loads_and_enters_table2(toy, tmp_path):
    from mjx_pursuit.runs.checkpoint import Checkpointer
    from mjx_pursuit.runs.evaluate import FINAL_EVAL_OFFSET, evaluate
    from mjx_pursuit.runs.loop import train
    from mjx_pursuit.runs.policies import load_policy
    from mjx_pursuit.runs.table2 import run_table2

    cfg = TrainConfig(
        algorithm=toy, pretrain="none", total_env_steps=64, eval_episodes=16, final_eval_episodes=16,
        env=EnvConfig(physics="pass_through", max_steps=20),
        ppo=mappo.PPOConfig(num_envs=8, rollout_steps=4, minibatches=1, updates_per_iteration=2))
    assert cfg.method == "toy"
    summary = train(cfg, tmp_path / "run", progress=False)
    assert summary["method"] == "toy" and summary["env_steps"] == 64
    # Its parameters were trained (some step gained reward) and checkpointed.
    got = Checkpointer(tmp_path / "run" / "checkpoints").restore_actor({"logits": jnp.zeros((1, 9))})
    assert got.step == cfg.iterations == 1 and float(np.abs(np.asarray(got.params["logits"])).max()) > 0
    loaded = load_policy(tmp_path / "run")
    assert loaded.method == "toy"
    again = evaluate(loaded.env, loaded.policy, episodes=16, seed=FINAL_EVAL_OFFSET)
    assert again["success_rate"]["mean"] == summary["final_eval"]["success_rate"]["mean"]
    assert again["reward"]["mean"] == pytest.approx(summary["final_eval"]["reward"]["mean"], abs=1e-5)
    doc = run_table2(cfg, 1, tmp_path / "t2", methods=[toy], progress=False)
    assert list(doc["rows"]) == [toy] and doc["paper"][toy] is None
    assert "| Toy (state-blind) |" in (tmp_path / "t2" / "table2.md").read_text()
