"""Do demonstrations pay? MAPPO from scratch against pretraining from a teacher, with the
remedies that make fine-tuning a clone work, on the same networks, seeds and budget.

Two parts:
- `diagnose`: why a clone stalls, measured at the start of fine-tuning: each seed's clone
  on the same held-out episodes as its teacher, greedy and sampling, so that its failures
  split into the teacher's own (the clone copied a local minimum) and its drift (it fails
  where the teacher captures); its entropy. The fine-tuning diagnostics (the critic's
  explained variance and value error on the clone's own rollouts, the advantages' spread,
  KL from the clone, entropy) are metrics of every MAPPO update (metrics.jsonl).
- `run_demonstrations`: arms of one `runs.study.run_study` per stage. `screen` tries each
  remedy on its own at a few seeds; `final` compares scratch, the paper's BCTD and the
  best variant per teacher at >= 5 seeds. Env steps count the demonstrations'.

Every arm is a `TrainConfig` of the preset with `--network` networks; the remedies are
fields of `BCTDConfig` and `PPOConfig` (`ARM_OVERRIDES`), so an arm is also one
`mjx-pursuit study --arm NAME=METHOD,FIELD=VALUE...`.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_pursuit.algorithms.bctd import with_epsilon
from mjx_pursuit.learning.losses import categorical_entropy
from mjx_pursuit.runs.config import TrainConfig
from mjx_pursuit.runs.evaluate import RULES, episode_stats, evaluation_keys
from mjx_pursuit.runs.overrides import apply_overrides
from mjx_pursuit.runs.records import to_json
from mjx_pursuit.runs.study import run_study
from mjx_pursuit.runs.trainer import get_trainer, teacher_policy

LEAN = ["bctd.num_envs=256"]
"""Demonstrations of 256 envs (32k env steps with the held-out envs) instead of 2048 (211k):
at the default preset's budget the paper's demonstrations cost a third of it."""

ARM_OVERRIDES: dict[str, tuple[str, list[str]]] = {
    "scratch": ("mappo", []),
    "bctd": ("bctd_mappo", []),
    "bctd_lean": ("bctd_mappo", LEAN),
    "warmup": ("bctd_mappo", LEAN + ["ppo.critic_warmup_updates=2", "ppo.actor_ramp_updates=4"]),
    "entropy": ("bctd_mappo", LEAN + ["ppo.ent_target=1.8"]),
    "kl": ("bctd_mappo", LEAN + ["ppo.kl_coef=1.0", "ppo.kl_decay=0.7"]),
    "filter": ("bctd_mappo", LEAN + ["bctd.filter_success=true"]),
    "guide": ("bctd_mappo", LEAN + ["ppo.guide_updates=8", "ppo.guide_steps=20"]),
    "td_only": ("bctd_mappo", LEAN + ["bctd.bc_weight=0"]),
    "smooth": ("bctd_mappo", LEAN + ["bctd.label_smoothing=0.7"]),
    "bc_lean": ("apf_mappo", LEAN),
}
"""Each arm: the method and its overrides of the preset (the teacher is set per study)."""

SCREEN = ("scratch", "bctd", "bctd_lean", "warmup", "entropy", "kl", "filter", "guide", "td_only", "smooth")


def arm_config(base: TrainConfig, arm: str, teacher: str, network: str = "mlp",
               extra: list[str] | None = None) -> TrainConfig:
    """The TrainConfig of `arm` (`ARM_OVERRIDES`, or 'NAME+NAME' for the union of two
    arms' overrides) taught by `teacher`, on `network` networks."""
    parts = arm.split("+")
    methods = {ARM_OVERRIDES[p][0] for p in parts}
    if len(methods) != 1:
        raise ValueError(f"arm {arm!r} combines arms of different methods {sorted(methods)}")
    cfg = base.with_method(methods.pop()).with_network(network)
    overrides = [o for p in parts for o in ARM_OVERRIDES[p][1]] + list(extra or [])
    if cfg.pretraining.uses_teacher:
        overrides.append(f"bctd.teacher={teacher}")
    return apply_overrides(cfg, list(dict.fromkeys(overrides)))


def run_demonstrations(base: TrainConfig, out: str | Path, arms: list[str], teachers: list[str], *,
                       seeds: int, seed: int = 0, network: str = "mlp", extra: list[str] | None = None,
                       progress: bool = True, compare: bool = True) -> dict:
    """One study per teacher in OUT/<teacher>/ (scratch is trained once, in the first
    teacher's, and read from there by the others). Returns {teacher: study document};
    compare=False trains only (`run_study`) and returns {}."""
    out = Path(out)
    docs = {}
    for i, teacher in enumerate(teachers):
        name = teacher_name(teacher)
        link = out / name / "scratch"
        if i and "scratch" in arms and not link.exists():  # the first teacher's scratch run stands in
            link.parent.mkdir(parents=True, exist_ok=True)
            link.symlink_to(Path("..") / teacher_name(teachers[0]) / "scratch")
        study_arms = {arm: arm_config(base, arm, teacher, network, extra) for arm in arms}
        doc = run_study(study_arms, out / name, seeds=seeds, seed=seed, progress=progress, title=f"teacher {name}",
                        compare=compare)
        if doc is not None:
            docs[name] = doc
    if compare:
        (out / "demonstrations.json").write_text(to_json(docs, indent=2))
    return docs


def teacher_name(teacher: str) -> str:
    """A folder name for a teacher: the rule's name, or the run directory's last parts."""
    return teacher if teacher in RULES else "policy_" + "_".join(Path(teacher).parts[-2:])


def diagnose(cfg: TrainConfig, out: str | Path, episodes: int = 1000, teacher_epsilon: float | None = None) -> dict:
    """The clones of `cfg` (its seeds, right after pretraining) against their teacher on the
    same `episodes` held-out episodes. Writes OUT/diagnosis.json and returns it."""
    trainer = get_trainer(cfg)
    env, nets = trainer.env, trainer.nets
    ts, pre_rows, demos = trainer.pretrain()
    pcfg = cfg.pretrain_config
    keys = evaluation_keys(cfg.seed + 12345, episodes)
    teacher = teacher_policy(env, pcfg.teacher)
    eps = pcfg.teacher_epsilon if teacher_epsilon is None else teacher_epsilon
    run = jax.jit(lambda k: episode_stats(env, with_epsilon(teacher, eps, env.n_actions), k))
    teach = jax.device_get(run(keys))["success"].astype(bool)

    def sampled(params):
        def act(states, key):
            logits = nets.actor.apply(params, states.obs)
            return jax.random.categorical(key, logits).astype(jnp.int32)
        return act

    def clone_stats(params):
        greedy = episode_stats(env, cfg.learner.greedy_policy(nets, params), keys)
        sample = episode_stats(env, sampled(params), keys)
        entropy = categorical_entropy(nets.actor.apply(params, jax.vmap(env.reset)(keys[:256]).obs)).mean()
        return greedy["success"], sample["success"], entropy

    greedy, sample, entropy = jax.device_get(jax.jit(jax.vmap(clone_stats))(ts.actor.params))
    per_seed = []
    for i, s in enumerate(trainer.seeds):
        g = greedy[i].astype(bool)
        per_seed.append({
            "seed": s, "greedy_success": float(g.mean()), "sampled_success": float(sample[i].mean()),
            "entropy_at_starts": float(entropy[i]),
            "heldout_accuracy": pre_rows[i][-1]["heldout_accuracy"] if pre_rows[i] else None,
            "demo_success_rate": demos[i].get("demo_success_rate"),
            # Of the episodes the greedy clone fails: the teacher fails them too (a local
            # minimum copied), or captures in them (the clone drifted from its teacher).
            "fails_with_teacher": float((~g & ~teach).mean()), "fails_alone": float((~g & teach).mean()),
            "captures_where_teacher_fails": float((g & ~teach).mean()),
        })
    doc = {"method": cfg.method, "teacher": pcfg.teacher, "teacher_epsilon": eps, "episodes": episodes,
           "teacher_success": float(teach.mean()), "per_seed": per_seed,
           "mean": {k: float(np.mean([p[k] for p in per_seed])) for k in per_seed[0]
                    if k != "seed" and per_seed[0][k] is not None}}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "diagnosis.json").write_text(json.dumps(doc, indent=2))
    return doc
