"""The shape every algorithm shares: each registered learner trains through the same loop
and loads back through the same path, and one unroll steps the env for training,
evaluation and rendering alike."""

import jax
import numpy as np
import pytest

from mjx_pursuit.algorithms import maddpg, mappo, qmix
from mjx_pursuit.algorithms.registry import LEARNERS
from mjx_pursuit.catalog import METHODS
from mjx_pursuit.env.config import EnvConfig
from mjx_pursuit.env.pursuit import PursuitEnv
from mjx_pursuit.learning.rollout import policy_act, rollout, unroll
from mjx_pursuit.runs.config import TrainConfig
from mjx_pursuit.runs.evaluate import FINAL_EVAL_OFFSET, chase_policy, episode_stats, evaluate, evaluation_keys

OFF = dict(num_envs=8, rollout_steps=4, buffer_capacity=256, batch_size=16, updates_per_rollout=1,
           learning_starts=16, hidden=(16,), updates_per_iteration=1)
# The pass-through physics on a scene of two pursuers and no obstacles traces and compiles
# in a fraction of the default env's time; the loop is the same.
TINY = TrainConfig(
    pretrain="none", total_env_steps=32, eval_episodes=16, final_eval_episodes=16,
    env=EnvConfig(physics="pass_through", max_steps=20),
    ppo=mappo.PPOConfig(num_envs=8, rollout_steps=4, epochs=1, minibatches=1, updates_per_iteration=1, hidden=(16,),
                        network="mlp"),  # the smoke run trains the entity networks
    qmix=qmix.QMIXConfig(**OFF, mixer_embed=4), maddpg=maddpg.MADDPGConfig(**OFF, logit_reg=0.0))


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory):
    from mjx_pursuit.scene.builder import write_scene

    return str(write_scene(tmp_path_factory.mktemp("scene") / "tiny.xml", 2, 0))


@pytest.mark.parametrize("name", list(LEARNERS))
def test_every_learner_trains_an_iteration_and_loads_back_for_evaluation(name, tiny_scene, tmp_path):
    """Train, checkpoint, load and evaluate through the one code path: the iteration learned
    (finite metrics, gradient steps taken, the actor changed), and the loaded greedy
    policy replays the run's own final evaluation exactly."""
    from mjx_pursuit.runs.checkpoint import Checkpointer, CheckpointError
    from mjx_pursuit.runs.loop import train
    from mjx_pursuit.runs.policies import load_policy
    from mjx_pursuit.runs.records import read_jsonl
    from mjx_pursuit.runs.trainer import get_trainer
    from mjx_pursuit.scene.builder import write_scene

    cfg = TINY.replace(algorithm=name, env=TINY.env.replace(scene=tiny_scene))
    summary = train(cfg, tmp_path / "run", progress=False)
    assert summary["method"] == name and summary["env_steps"] == 32
    row = read_jsonl(tmp_path / "run" / "metrics.jsonl")[-1]
    assert {"train_success_rate", "train_episode_return", "iteration_episodes", "success_rate"} <= set(row)
    assert all(np.isfinite(v) for v in row.values() if isinstance(v, float)), row
    assert row.get("learning", 1.0) == 1.0  # off-policy: past learning_starts, gradient steps were taken
    for grad in ("grad_norm", "actor_grad_norm", "critic_grad_norm"):  # MADDPG's actor gradient comes
        assert row.get(grad, 1.0) > 0.0, grad                       # through Gumbel-softmax relaxations
    tr = get_trainer(cfg)  # the run's own compiled pieces, cached
    keys = jax.random.split(jax.random.PRNGKey(0), 1)
    template = jax.eval_shape(jax.vmap(lambda k: tr.learner.init_actor(tr.env, tr.nets, k)), keys)
    ckpt = Checkpointer(tmp_path / "run" / "checkpoints")
    first, last = (jax.tree.leaves(ckpt.restore_actor(template, step).params) for step in (0, 1))
    assert max(float(np.abs(a - b).max()) for a, b in zip(first, last, strict=True)) > 0
    got = load_policy(tmp_path / "run")
    assert got.method == name and got.step == 1
    other = write_scene(tmp_path / "three.xml", 3, 2)  # fixed-size networks read only their own counts
    with pytest.raises(CheckpointError, match="fixed-size networks for 2 pursuers .* train with --network entity"):
        load_policy(tmp_path / "run", scene=str(other))
    again = evaluate(got.env, got.policy, episodes=16, seed=FINAL_EVAL_OFFSET)
    for metric in ("success_rate", "episode_length", "reward", "collisions_per_episode"):
        assert again[metric]["mean"] == pytest.approx(summary["final_eval"][metric]["mean"], abs=1e-5), metric


def test_method_names_are_an_algorithm_and_its_pretraining():
    for name, m in METHODS.items():
        cfg = TINY.with_method(name)
        assert (cfg.algorithm, cfg.pretrain, cfg.method) == (m.algorithm, m.pretrain, name)
        assert type(cfg.algo) is type(getattr(cfg, LEARNERS[m.algorithm].config_field))
    assert TINY.replace(algorithm="mappo", pretrain="bc").method == "apf_mappo"
    with pytest.raises(ValueError, match="cannot start from a pretrained"):
        TINY.replace(algorithm="qmix", pretrain="bctd")
    with pytest.raises(ValueError, match="pretrain"):
        TINY.replace(pretrain="dagger")
    with pytest.raises(ValueError, match="fine-tunes"):
        TINY.replace(algorithm="qmix", pretrain="none", init_from="/some/run")
    with pytest.raises(ValueError, match="scene family"):
        TINY.replace(algorithm="maddpg", pretrain="none", env=TINY.env.replace(pursuer_counts=(1, 2)))
    assert TrainConfig.from_dict(TINY.to_dict()) == TINY
    # The networks a method gets by default: the learner's (entity) from scratch, the
    # pretraining's (MLP) after it, the config's when it names one.
    assert TINY.replace(ppo=mappo.PPOConfig()).algo.network == "entity"
    assert TINY.replace(ppo=mappo.PPOConfig()).with_method("bctd_mappo").algo.network == "mlp"
    assert TINY.replace(ppo=mappo.PPOConfig()).with_method("bctd_mappo").with_network("entity").algo.network == "entity"
    with pytest.raises(ValueError, match="has its own networks"):
        TINY.replace(algorithm="qmix").with_network("entity")


def test_nothing_above_the_algorithms_names_a_learner_or_a_pretraining():
    """runs/ and the CLI read the records' capabilities: no string in them is a learner's,
    a method's or a pretraining's name (the no-op pretraining's "none" is a common word,
    and `registry.PRETRAININGS_NONE` names it). The check finds a name where one is."""
    import ast
    from pathlib import Path

    from mjx_pursuit.algorithms.registry import PRETRAININGS

    names = (set(LEARNERS) | set(METHODS) | set(PRETRAININGS)) - {"none"}

    def named(source: str) -> list[str]:
        return [n.value for n in ast.walk(ast.parse(source))
                if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value in names]

    assert named('if cfg.algorithm == "mappo":\n    pass') == ["mappo"]  # the check can fail
    root = Path(__file__).resolve().parents[1] / "mjx_pursuit"
    found = {str(p.relative_to(root)): named(p.read_text())
             for p in [*sorted((root / "runs").glob("*.py")), root / "cli.py"]}
    assert not {k: v for k, v in found.items() if v}, found


def test_one_unroll_gives_training_evaluation_and_rendering_the_same_states():
    """Training's auto-resetting rollout, evaluation and the recorder step the same states
    from the same starts: equal until each env's first done."""
    from mjx_pursuit.render.record import rollout_states

    env = PursuitEnv(EnvConfig(physics="pass_through"))
    policy, episodes = chase_policy(env), 8  # chase ignores its key
    keys = evaluation_keys(0, episodes)
    starts = jax.vmap(env.reset)(keys)
    frames = lambda before, a, after: (after.pos, after.obs, after.done)
    k_roll = jax.random.PRNGKey(5)

    def both(starts):
        _, tr = rollout(env, policy_act(policy), starts, k_roll, env.config.max_steps)
        step_keys = jax.random.split(jax.random.split(k_roll)[1], env.config.max_steps)
        _, plain = unroll(jax.vmap(env.step), policy_act(policy), starts, step_keys, frames)
        return tr, plain

    tr, (pos, obs, done) = jax.device_get(jax.jit(both)(starts))
    first = done.argmax(axis=0)  # [B]
    assert done.any(axis=0).all() and (first < env.config.max_steps - 1).any()  # some episodes end early
    recorded = rollout_states(env, policy, seed=0, episodes=episodes)
    stats = jax.device_get(jax.jit(lambda k: episode_stats(env, policy, k))(keys))
    for b, ep in enumerate(recorded):
        t = first[b]
        # Training sees the observation each step started from: the reset's, then the plain unroll's.
        # Equal to float rounding: separately compiled programs may round differently (the
        # suite compiles at XLA's -O0, where they do), and the outcomes below are exact.
        np.testing.assert_allclose(tr.obs[1:t + 1, b], obs[:t, b], rtol=0, atol=5e-3)
        np.testing.assert_array_equal(tr.done[:t + 1, b], done[:t + 1, b])
        # Rendering records the plain unroll's states up to the first done; evaluation reads its outcome there.
        assert ep.length == t + 1 == int(stats["length"][b])
        np.testing.assert_allclose(ep.pos[1:], pos[:t + 1, b], rtol=0, atol=5e-3)
        assert ep.success == bool(stats["success"][b])



def test_a_method_with_overrides_is_a_variant_of_its_pair():
    """A method that sets config fields on top of its learner and pretraining: with_method
    applies them, and a config that holds them is named for it, one without for the pair."""
    from mjx_pursuit import catalog
    from mjx_pursuit.runs.config import PRESETS

    catalog.METHODS["kl_bctd_mappo"] = catalog.Method("mappo", "bctd", "BCTD (KL) + MAPPO",
                                                      overrides=("ppo.kl_coef=0.5", "bctd.num_envs=256"))
    try:
        cfg = PRESETS["default"].with_method("kl_bctd_mappo")
        assert (cfg.ppo.kl_coef, cfg.bctd.num_envs, cfg.method) == (0.5, 256, "kl_bctd_mappo")
        assert cfg.replace(ppo=cfg.ppo.replace(kl_coef=0.0)).method == "bctd_mappo"
        assert PRESETS["default"].with_method("bctd_mappo").method == "bctd_mappo"
    finally:
        catalog.METHODS.pop("kl_bctd_mappo")
