"""Training end to end: a smoke run learns, checkpoints round-trip, a killed run resumes,
and evaluating a checkpoint on an incompatible scene is refused by name."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from conftest import smoke_config

from mjx_pursuit.algorithms import mappo
from mjx_pursuit.runs import loop as train_mod
from mjx_pursuit.runs.checkpoint import Checkpointer, CheckpointError
from mjx_pursuit.runs.policies import load_policy
from mjx_pursuit.runs.rundir import RunError

SMOKE = smoke_config()


def test_smoke_training_beats_random_and_writes_outputs(smoke_run):
    from mjx_pursuit.runs.evaluate import evaluate, random_policy

    out, summary = smoke_run
    for name in ["config.json", "scene.xml", "metrics.jsonl", "pretrain.jsonl", "summary.json", "curves.png"]:
        assert (out / name).exists(), name
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(SMOKE.iterations + 1))
    for key in ["env_steps", "episodes", "wall_s", "success_rate", "episode_length", "reward", "policy_loss"]:
        assert key in rows[-1]
    # "episodes" is the running total of training episodes, the sum of each epoch's count.
    np.testing.assert_allclose([r["episodes"] for r in rows[1:]],
                               np.cumsum([r["iteration_episodes"] for r in rows[1:]]))
    assert rows[-1]["episodes"] > rows[1]["episodes"] > 0
    env = train_mod.get_trainer(SMOKE).env
    random = evaluate(env, random_policy(env), episodes=SMOKE.final_eval_episodes)
    final = summary["final_eval"]
    assert final["episodes"] == SMOKE.final_eval_episodes
    # On the task itself random pursuers almost never surround the evader; the smoke
    # budget (BC from APF, then 10k env steps of MAPPO) learns a clear fraction of it.
    assert final["success_rate"]["mean"] > random["success_rate"]["mean"] + 0.05
    saved = json.loads((out / "config.json").read_text())
    assert (saved["algorithm"], saved["pretrain"], saved["ppo"]["network"]) == ("mappo", "bctd", "entity")
    # BCTD pretraining learned: the clone agrees with the expert more, the critic fits better.
    pre = [json.loads(x) for x in (out / "pretrain.jsonl").read_text().splitlines()]
    assert pre[-1]["heldout_accuracy"] > pre[0]["heldout_accuracy"] + 0.05 and pre[-1]["heldout_accuracy"] > 0.4
    assert pre[-1]["value_loss"] < pre[0]["value_loss"]


def test_refuses_to_overwrite_a_run(smoke_run):
    out, _ = smoke_run
    before = (out / "metrics.jsonl").read_text()
    with pytest.raises(FileExistsError, match="--resume"):
        train_mod.train(SMOKE, out, progress=False)
    assert (out / "metrics.jsonl").read_text() == before


def test_checkpoint_round_trip_gives_identical_actions(smoke_run, pass_env):
    out, _ = smoke_run
    env, policy, *_ = load_policy(out)
    tr = train_mod.get_trainer(SMOKE)
    ts, _ = Checkpointer(out / "checkpoints").restore_latest(tr.template)
    states = env.batch_reset(jax.random.split(jax.random.PRNGKey(9), 64))
    restored = policy(states, None)
    actor_params = jax.tree.map(lambda x: x[0], ts.actor_params)  # seed axis [K = 1]
    direct = mappo.greedy_policy(tr.nets, actor_params)(states, None)
    np.testing.assert_array_equal(np.asarray(restored), np.asarray(direct))
    # and they are the parameters the run ended with: the last epoch's checkpoint
    assert Checkpointer(out / "checkpoints").steps()[-1] == SMOKE.iterations


def test_resume_after_a_kill(tmp_path, monkeypatch):
    """Killed in its second epoch, a run resumes from its last checkpoint to the end. (A
    small run on the pass-through physics: the machinery is the same and compiles quicker.)"""
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.scene.builder import write_scene

    scene = write_scene(tmp_path / "two.xml", 2, 1)
    cfg = SMOKE.replace(pretrain="none", total_env_steps=3 * 8 * 4, eval_episodes=16, final_eval_episodes=16,
                        env=EnvConfig(scene=str(scene), physics="pass_through", max_steps=20),
                        ppo=SMOKE.ppo.replace(num_envs=8, rollout_steps=4, minibatches=1, updates_per_iteration=1,
                                              hidden=(16,), network="mlp"))
    out = tmp_path / "killed"
    tr = train_mod.get_trainer(cfg)
    real_epoch = tr.iteration_fn
    calls = {"n": 0}

    def dies_on_second_epoch(ts):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt("simulated kill")
        return real_epoch(ts)

    monkeypatch.setattr(tr, "iteration_fn", dies_on_second_epoch)
    with pytest.raises(KeyboardInterrupt):
        train_mod.train(cfg, out, progress=False)
    monkeypatch.setattr(tr, "iteration_fn", real_epoch)
    assert Checkpointer(out / "checkpoints").steps() == [0, 1]
    # A half-written step (orbax's temporary directory) must not be taken for the latest.
    (out / "checkpoints" / "2.orbax-checkpoint-tmp-123").mkdir()
    summary = train_mod.train(cfg, out, resume=True, progress=False)
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(cfg.iterations + 1))
    assert rows[-1]["env_steps"] == cfg.iterations * cfg.ppo.env_steps_per_update * cfg.ppo.updates_per_iteration
    assert summary["final_eval"]["episodes"] == cfg.final_eval_episodes


def test_resume_needs_the_same_config(smoke_run):
    out, _ = smoke_run
    with pytest.raises(ValueError, match=r"differs .* in seed \(run: 0, asked: 5\)"):
        train_mod.train(dataclasses.replace(SMOKE, seed=5), out, resume=True, progress=False)
    other = dataclasses.replace(SMOKE, ppo=dataclasses.replace(SMOKE.ppo, compute_dtype="bfloat16"))
    with pytest.raises(ValueError, match=r"ppo.compute_dtype \(run: 'float32', asked: 'bfloat16'\).*--set"):
        train_mod.train(other, out, resume=True, progress=False)


def test_resume_reads_a_config_from_before_newer_fields(tmp_path):
    """A run whose config.json predates fields added later (they take their defaults)
    can be resumed; one that cannot be read is refused by name."""
    import json

    out = tmp_path / "old"
    train_mod.start_out_dir(SMOKE, out, train_mod.check_out_dir(SMOKE, out, resume=False))
    saved = json.loads((out / "config.json").read_text())
    del saved["ppo"]["compute_dtype"], saved["env"]["mjx_substep"]
    (out / "config.json").write_text(json.dumps(saved))
    train_mod.check_out_dir(SMOKE, out, resume=True)  # no error
    saved["ppo"]["no_such_field"] = 1
    (out / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="not a config this version can read"):
        train_mod.check_out_dir(SMOKE, out, resume=True)


def test_an_entity_policy_plays_scenes_of_other_counts_and_missing_checkpoints_are_refused(smoke_run, tmp_path,
                                                                                           capsys):
    """The smoke run's entity networks, trained on 3 pursuers, 1 evader and 4 obstacles,
    play a scene of 5 pursuers, 2 evaders and 8 obstacles through `eval --checkpoint
    --scene`, unchanged."""
    from mjx_pursuit.cli import main
    from mjx_pursuit.scene.builder import write_scene

    out, _ = smoke_run
    scene = write_scene(tmp_path / "five.xml", 5, 8, n_evaders=2)
    assert main(["eval", "--checkpoint", str(out), "--scene", str(scene), "--episodes", "16"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["scene"] == str(scene.resolve()) and got["episodes"] == 16
    assert 0.0 <= got["evaders_captured"]["mean"] <= 2.0
    assert 0.0 <= got["success_rate"]["mean"] <= 1.0 and np.isfinite(got["reward"]["mean"])
    with pytest.raises(RunError, match="no config.json"):
        load_policy(tmp_path)
    empty = tmp_path / "run"
    empty.mkdir()
    for name in ("config.json", "scene.xml"):
        (empty / name).write_bytes((out / name).read_bytes())
    with pytest.raises(CheckpointError, match="no checkpoint found"):
        load_policy(empty)


def test_a_run_starts_from_another_runs_networks_on_another_scene(smoke_run, tmp_path, capsys):
    """--init-from: a MAPPO run on a scene of other counts starts from the smoke run's
    newest actor, critic and value normalisation; a source without entity networks or
    without a run is refused in one line, and nothing is written."""
    from mjx_pursuit.cli import main
    from mjx_pursuit.runs.trainer import Trainer
    from mjx_pursuit.scene.builder import write_scene

    out, _ = smoke_run
    scene = write_scene(tmp_path / "five.xml", 5, 8, n_evaders=2)
    cfg = SMOKE.replace(pretrain="none", init_from=str(out),
                        env=SMOKE.env.replace(scene=str(scene), physics="pass_through"))
    ts, rows, demos = Trainer(cfg).pretrain()
    source, _ = Checkpointer(out / "checkpoints").restore_latest(train_mod.get_trainer(SMOKE).template)
    assert rows == [[]] and demos[0]["demo_env_steps"] == 0 and ts.env_states.pos.shape[2:] == (5 + 2, 2)
    for name in ("actor.params", "critic.params", "value_norm"):
        get = lambda ts, name=name: ts.value_norm if name == "value_norm" else getattr(ts, name.split(".")[0]).params
        for a, b in zip(jax.tree.leaves(get(ts)), jax.tree.leaves(get(source)), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    with pytest.raises(ValueError, match="one that fine-tunes .* without pretraining"):
        cfg.replace(pretrain="bctd")
    mlp = SMOKE.with_network("mlp").replace(pretrain="none", init_from=str(out))
    source_cfg = json.loads((out / "config.json").read_text())
    fake = tmp_path / "mlp_run"
    fake.mkdir()
    (fake / "config.json").write_text(json.dumps({**source_cfg, "ppo": {**source_cfg["ppo"], "network": "mlp"}}))
    (fake / "scene.xml").write_bytes((out / "scene.xml").read_bytes())
    with pytest.raises(ValueError, match="a warm start takes networks that run on any"):
        Trainer(mlp.replace(init_from=str(fake)))
    assert main(["train", "--init-from", str(tmp_path / "nothing"), "--out", str(tmp_path / "new")]) == 2
    assert "not a training run directory" in capsys.readouterr().err and not (tmp_path / "new").exists()


def test_corrupt_checkpoint_falls_back_by_name_or_fails_clearly(smoke_run, tmp_path):
    import shutil

    out, _ = smoke_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    steps = Checkpointer(copy / "checkpoints").steps()
    for f in (copy / "checkpoints" / str(steps[-1])).rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    got = load_policy(copy)  # the older step, saying so
    assert got.step == steps[-2]
    assert f"using checkpoint step {steps[-2]}" in got.note and f"step {steps[-1]} cannot be restored" in got.note
    with pytest.raises(CheckpointError, match=f"step {steps[-1]} .* cannot be restored"):
        load_policy(copy, step=steps[-1])
    for step in steps:
        for f in (copy / "checkpoints" / str(step)).rglob("*"):
            if f.is_file():
                f.write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="could be restored"):
        load_policy(copy)


@pytest.mark.slow
def test_several_seeds_train_together(tmp_path):
    cfg = dataclasses.replace(SMOKE.with_method("mappo"), seeds=2, seed=3)
    out = tmp_path / "group"
    summary = train_mod.train(cfg, out, progress=False)
    assert [s["seed"] for s in summary["per_seed"]] == [3, 4]
    for s in (3, 4):
        assert (out / f"seed_{s}" / "metrics.jsonl").exists() and (out / f"seed_{s}" / "curves.png").exists()
    r3, r4 = ([json.loads(x) for x in (out / f"seed_{s}" / "metrics.jsonl").read_text().splitlines()] for s in (3, 4))
    assert r3[-1]["reward"] != r4[-1]["reward"]  # different seeds, different runs
    env, policy, *_ = load_policy(out / "seed_4")
    states = env.batch_reset(jax.random.split(jax.random.PRNGKey(0), 8))
    assert policy(states, None).shape == (8, env.n_agents)
    with pytest.raises(CheckpointError, match="seed_<s>"):
        load_policy(out)
