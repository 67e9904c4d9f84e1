"""The studies: each script in scripts/ is a thin front of `mjx_pursuit.studies` (it
answers --help, names how to run it, and imports no private name of the package), the
studies sit on the top floor, and the study functions do what their scripts promise, one
of them end to end through the shared runner on a tiny config."""

import ast
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "mjx_pursuit"
STUDY_SCRIPTS = ("density_sweep", "bc_ablation", "compare_runs", "zero_shot", "calibrate", "penetration",
                 "slide_figure", "demonstrations")


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"script_{name}", ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", STUDY_SCRIPTS)
def test_study_script_answers_help_and_says_how_to_run_it(name, capsys):
    module = _script(name)
    assert f"python scripts/{name}.py" in module.__doc__, "the docstring says how to run the script"
    with pytest.raises(SystemExit) as e:
        module.main(["--help"])
    assert e.value.code == 0
    assert module.__doc__.split()[0] in capsys.readouterr().out


def private_names(source: str) -> list[str]:
    """The private names of mjx_pursuit that `source` imports (`from mjx_pursuit.x import
    _y`) or reaches through an imported package module (`x._y`)."""
    tree = ast.parse(source)
    modules, found = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("mjx_pursuit"):
            found += [f"{node.module}.{a.name}" for a in node.names if a.name.startswith("_")]
            modules |= {a.asname or a.name for a in node.names}
        elif isinstance(node, ast.Import):
            modules |= {a.asname or a.name.split(".")[0] for a in node.names if a.name.startswith("mjx_pursuit")}
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in modules:
                found.append(f"{ast.unparse(node.value)}.{node.attr}")
    return found


def test_the_private_name_check_catches_both_forms():
    assert private_names("from mjx_pursuit.cli import _family, main") == ["mjx_pursuit.cli._family"]
    assert private_names("from mjx_pursuit import cli\ncli._family('2-5,0-6,1-2')") == ["cli._family"]
    assert private_names("import mjx_pursuit.cli\nmjx_pursuit.cli._arm('a=mappo')") == ["mjx_pursuit.cli._arm"]
    assert private_names("from mjx_pursuit.checks import parse_count_ranges\nx = {}.__len__()") == []


def test_scripts_import_no_private_names_of_the_package():
    found = {f.name: names for f in sorted((ROOT / "scripts").glob("*.py"))
             if (names := private_names(f.read_text()))}
    assert not found, f"scripts use private names of mjx_pursuit: {found}"


def test_nothing_below_the_studies_imports_them():
    up = []
    for f in sorted(PACKAGE.rglob("*.py")):
        if "studies" in f.relative_to(PACKAGE).parts:
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            names = ([node.module or ""] if isinstance(node, ast.ImportFrom)
                     else [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            up += [f"{f.relative_to(ROOT)}: {n}" for n in names if n.startswith("mjx_pursuit.studies")]
    assert not up, f"a floor below imports the studies: {up}"


def _run_dir(path: Path, success: float, wall: float) -> Path:
    path.mkdir(parents=True)
    (path / "summary.json").write_text(json.dumps({"final_eval": {"success_rate": {"mean": success}},
                                                   "wall_s": wall, "compile_s": wall / 2}))
    (path / "metrics.jsonl").write_text("\n".join(json.dumps({"env_steps": s, "success_rate": success,
                                                              "train_env_steps_per_s": wall})
                                                  for s in (0, 100)) + "\n")
    return path


def test_compare_runs_ignores_timings_and_names_each_difference(tmp_path, capsys):
    from mjx_pursuit.studies.compare import compare_runs

    a = _run_dir(tmp_path / "a", 0.5, 10.0)
    assert compare_runs(a, _run_dir(tmp_path / "b", 0.5, 99.0)) == 0  # only timings differ
    assert compare_runs(a, _run_dir(tmp_path / "c", 0.75, 10.0)) == 1
    out = capsys.readouterr().out
    assert "final_eval.success_rate.mean: 0.5 != 0.75" in out and "[1].success_rate" in out
    (tmp_path / "d").mkdir()
    assert compare_runs(a, tmp_path / "d") == 1 and "missing in" in capsys.readouterr().out
    assert compare_runs(tmp_path / "d", a) == 2


def test_box_scene_edits_only_the_obstacles_asked_for(tmp_path):
    import mujoco

    from mjx_pursuit.studies.scenes import box_scene

    for obstacles, boxes in (((0, 1, 2), {0, 1, 2}), ((0,), {0})):
        model = mujoco.MjModel.from_xml_path(str(box_scene(tmp_path / f"box{len(boxes)}.xml", obstacles)))
        kinds = {k: int(model.geom_type[model.geom(f"obstacle{k}").id]) for k in range(3)}
        assert kinds == {k: mujoco.mjtGeom.mjGEOM_BOX if k in boxes else mujoco.mjtGeom.mjGEOM_CYLINDER
                         for k in range(3)}
    with pytest.raises(ValueError, match="obstacle7"):
        box_scene(tmp_path / "none.xml", (7,))


def test_zero_shot_arms_train_the_family_and_a_specialist_per_scene(tmp_path):
    from mjx_pursuit.checks import parse_count_ranges
    from mjx_pursuit.env.pursuit import PursuitEnv
    from mjx_pursuit.studies.zero_shot import base_config, held_out_scenes, zero_shot_arms

    held = held_out_scenes(tmp_path / "scenes", (4, 5, 2), (6, 2, 1))
    base = base_config(1000, combiner="attention", preset="smoke")
    arms = zero_shot_arms(base, parse_count_ranges("2-5,0-6,1-2"), held, tmp_path / "scratch")
    assert list(arms) == ["family", *(f"specialist_{i}" for i in range(4))]
    fam = arms["family"].env
    assert (fam.pursuer_counts, fam.obstacle_counts, fam.evader_counts) == ((2, 5), (0, 6), (1, 2))
    env = PursuitEnv(fam)  # the family's builder scene holds the largest counts
    assert (env.n_agents, env.n_obstacles, env.n_evaders) == (5, 6, 2)
    assert {a.method for a in arms.values()} == {"mappo"} and {a.ppo.combiner for a in arms.values()} == {"attention"}
    assert [a.env.scene for n, a in arms.items() if n != "family"] == [str(s) for s in held.values()]
    assert list(zero_shot_arms(base, ((2, 3), (1, 1), (1, 1)), held, tmp_path / "s2", specialists=False)) == [
        "family"]


def test_calibration_chose_the_task_defaults():
    """The calibration's chosen candidate is what EnvConfig and the packaged scene hold."""
    from mjx_pursuit.env.config import EnvConfig
    from mjx_pursuit.env.pursuit import PursuitEnv
    from mjx_pursuit.studies.calibration import CHOSEN, SCENE_KEYS, meets, to_markdown

    cfg = EnvConfig()
    assert {k: getattr(cfg, k) for k in CHOSEN if k not in SCENE_KEYS} == {
        k: v for k, v in CHOSEN.items() if k not in SCENE_KEYS}
    env = PursuitEnv(cfg, check_placement=False)
    assert env.n_obstacles == CHOSEN["n_obstacles"]
    assert list(env.layout.obstacle_radius) == pytest.approx([CHOSEN["obstacle_radius"]] * env.n_obstacles)
    row = dict(CHOSEN, random_success=0.01, chase_success=0.4, apf_success=0.3, apf_success_within_20=0.1)
    assert meets(row) and not meets(dict(row, chase_success=0.6))
    assert to_markdown([row]).splitlines()[-1].endswith("| yes |")


def test_speedup_is_none_or_a_bound_where_seeds_missed():
    from mjx_pursuit.studies.density import speedup

    def arm(iqm, reached):
        return {"seeds": [0, 1], "steps_to_0.9_iqm": (iqm, iqm, iqm), "reached_0.9": reached}

    assert speedup({"mappo": arm(300.0, 2), "bctd_mappo": arm(100.0, 2)}, 0.9) == (3.0, False)
    assert speedup({"mappo": arm(300.0, 1), "bctd_mappo": arm(100.0, 2)}, 0.9) == (3.0, True)
    assert speedup({"mappo": arm(300.0, 2), "bctd_mappo": arm(100.0, 1)}, 0.9) == (None, False)


@pytest.mark.slow  # the demonstrations study's test takes the same path through the runner
def test_density_study_trains_both_arms_through_the_runner(tmp_path):
    """One obstacle count, one seed, the smoke preset without contacts and small
    evaluations: both arms train through `run_study`, and density.json reads its results."""
    from mjx_pursuit.runs.config import PRESETS
    from mjx_pursuit.studies.density import run_density

    smoke = PRESETS["smoke"]
    base = smoke.replace(env=smoke.env.replace(physics="pass_through"), total_env_steps=3200, eval_episodes=16,
                         final_eval_episodes=16)
    report = run_density(base, [1], tmp_path, seeds=1, progress=False)
    (row,) = report["rows"]
    assert row["obstacles"] == 1 and set(row) >= {"mappo", "bctd_mappo", "speedup", "speedup_is_lower_bound"}
    assert row["bctd_mappo"]["demo_env_steps"][0] > 0 == row["mappo"]["demo_env_steps"][0]
    assert row["speedup"] is None or row["speedup"] > 0
    assert json.loads((tmp_path / "density.json").read_text())["rows"][0]["obstacles"] == 1
    study = json.loads((tmp_path / "study.json").read_text())
    assert set(study["arms"]) == {"m1_mappo", "m1_bctd_mappo"}
    for name in ("density.png", "curves.png", "study.md", "m1_mappo/summary.json", "m1_bctd_mappo/summary.json"):
        assert (tmp_path / name).exists(), name


def test_the_runner_compares_finished_arms_with_iqm_intervals_and_censoring(tmp_path):
    """Arms already trained (a summary.json each) are read, not trained: their IQMs, the
    seeds that reached each threshold, a seed that never did counted at the budget, and
    the demonstrations' steps added to every evaluation's env steps."""
    from mjx_pursuit.runs.config import PRESETS
    from mjx_pursuit.runs.records import to_json
    from mjx_pursuit.runs.study import run_study

    base = PRESETS["smoke"].replace(total_env_steps=400)
    curves = {"fast": ([0.0, 0.6, 0.95, 0.95], [0.0, 0.5, 0.92, 0.96], 0.0),
              "slow": ([0.0, 0.2, 0.55, 0.85], [0.0, 0.3, 0.6, 0.7], 50.0)}
    for arm, (*seeds, demo) in curves.items():
        per_seed = []
        for s, ys in enumerate(seeds):
            d = tmp_path / arm / f"seed_{s}"
            d.mkdir(parents=True)
            rows = [{"env_steps": 100.0 * k, "success_rate": y} | ({"demo_env_steps": demo} if k == 0 else {})
                    for k, y in enumerate(ys)]
            (d / "metrics.jsonl").write_text("".join(to_json(r) + "\n" for r in rows))
            per_seed.append({"seed": s, "final_eval": {"success_rate": {"mean": ys[-1]}}, "demo_env_steps": demo,
                             "total_env_steps": 300.0 + demo})
        (tmp_path / arm / "summary.json").write_text(to_json({"per_seed": per_seed}))
    arms = {"fast": base.with_method("mappo"), "slow": base.with_method("bctd_mappo")}
    doc = run_study(arms, tmp_path, seeds=2, progress=False)
    fast, slow = doc["arms"]["fast"], doc["arms"]["slow"]
    assert fast["steps_to_0.5"] == [100.0, 100.0] and fast["steps_to_0.9"] == [200.0, 200.0]
    assert slow["steps_to_0.5"] == [250.0, 250.0] and slow["steps_to_0.9"] == [None, None]
    assert slow["reached_0.9"] == 0 and slow["steps_to_0.9_iqm"][0] == 350.0  # counted at the budget
    low, point, high = slow["final_success_iqm"][1], slow["final_success_iqm"][0], slow["final_success_iqm"][2]
    assert low <= point <= high and point == pytest.approx(0.775) and low < high
    text = (tmp_path / "study.md").read_text()
    assert "| slow | bctd_mappo |" in text and "≥ " in text
    assert (tmp_path / "curves.png").stat().st_size > 10_000


@pytest.mark.slow  # the runner's statistics are checked on finished arms above; this trains
def test_demonstrations_study_runs_end_to_end_on_the_smoke_preset(tmp_path):
    """Two teachers, scratch and a remedy, one seed, without contacts: each teacher's study
    holds scratch's numbers beside its own arms, the remedy's overrides are in its config,
    and the diagnosis splits the clone's failures against its teacher's."""
    from mjx_pursuit.runs.config import PRESETS
    from mjx_pursuit.studies import demonstrations as demos

    smoke = PRESETS["smoke"]
    base = smoke.replace(env=smoke.env.replace(physics="pass_through"), total_env_steps=3200, eval_episodes=16,
                         final_eval_episodes=16)
    # A remedy arm whose MAPPO program is scratch's (the remedies' own effects are tested in
    # test_remedies.py): the compiled programs are shared through the compilation cache.
    docs = demos.run_demonstrations(base, tmp_path, ["scratch", "filter"], ["apf", "apf_slots"], seeds=1,
                                    extra=["bctd.num_envs=64"], progress=False)
    assert set(docs) == {"apf", "apf_slots"}
    for doc in docs.values():
        assert set(doc["arms"]) == {"scratch", "filter"}
        assert doc["arms"]["filter"]["demo_env_steps"][0] > 0 == doc["arms"]["scratch"]["demo_env_steps"][0]
    taught = json.loads((tmp_path / "apf_slots" / "filter" / "config.json").read_text())
    assert taught["bctd"]["teacher"] == "apf_slots" and taught["bctd"]["filter_success"] is True
    assert (tmp_path / "apf_slots" / "scratch").is_symlink()  # trained once, with the first teacher
    assert json.loads((tmp_path / "demonstrations.json").read_text()).keys() == docs.keys()
    # The filter arm's own config: its pretraining program is compiled already.
    diag = demos.diagnose(demos.arm_config(base, "filter", "apf_slots", extra=["bctd.num_envs=64"]), tmp_path,
                          episodes=32)
    (seed,) = diag["per_seed"]
    assert seed["fails_with_teacher"] + seed["fails_alone"] == pytest.approx(1 - seed["greedy_success"])
    assert 0 <= seed["sampled_success"] <= 1 and seed["entropy_at_starts"] > 0
