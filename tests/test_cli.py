"""The command line: evaluation JSON, clear errors with exit code 2, and the guard against
the jaxlib CPU deadlock in batched mjx.step."""

import json
import os
import subprocess
import sys
import textwrap
import types

import pytest

from mjx_pursuit.cli import main


@pytest.mark.slow
def test_eval_prints_the_json_summary(capsys, tmp_path):
    from mjx_pursuit.scene.builder import write_scene

    scene = write_scene(tmp_path / "two.xml", 2, 1)  # a scene that compiles quicker than the default
    assert main(["eval", "--method", "random", "--episodes", "50", "--seed", "1", "--scene", str(scene)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ["success_rate", "episode_length", "reward", "collisions_per_episode"]:
        assert set(out[key]) == {"mean", "std"}
    assert out["episodes"] == 50 and out["wall_s"] > 0
    assert out["episode_length"]["mean"] <= 50


@pytest.mark.parametrize("argv", [
    ["eval"],
    ["eval", "--method", "genius"],
    ["eval", "--method", "apf", "--episodes", "0"],
    ["train", "--method", "apf_mappo"],  # no --out
])
def test_bad_arguments_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert "error" in capsys.readouterr().err


def test_an_error_raised_while_jax_traces_is_one_line_without_jax_s_note(capsys):
    """An error raised inside a traced function (the Warp pool's limit, say) reaches the
    command line with JAX's note on the frames it hid; the one line keeps the other notes."""
    import jax
    import jax.numpy as jnp

    from mjx_pursuit.cli import _error

    def refuse(x):
        raise ValueError("stepped over 128 envs; set EnvConfig.warp_envs to at least 128")

    with pytest.raises(ValueError) as caught:
        jax.jit(refuse)(jnp.zeros(3))
    caught.value.add_note("nothing of the run was kept")
    assert any("JAX has removed" in n for n in getattr(caught.value, "__notes__", ())), "JAX no longer adds its note"
    assert _error(types.SimpleNamespace(command="train"), caught.value, str(caught.value)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "JAX has removed" not in err and "nothing of the run was kept" in err


def test_train_set_overrides_the_preset_and_refuses_the_task(tmp_path, capsys, monkeypatch):
    """`train --set FIELD=VALUE` reaches the config train gets; an override of the frozen
    task or a bad value exits 2 naming it, before anything is written."""
    from mjx_pursuit.runs import loop as train_mod
    from mjx_pursuit.runs.config import PRESETS

    got = {}
    monkeypatch.setattr(train_mod, "train", lambda cfg, out, **kw: got.update(cfg=cfg) or {})
    main(["train", "--preset", "paper", "--out", str(tmp_path / "a"),
          "--set", "ppo.compute_dtype=float32", "--set", "ppo.actor_lr=3e-4"])
    assert got["cfg"].ppo.compute_dtype == "float32" and got["cfg"].ppo.actor_lr == 3e-4
    assert got["cfg"].ppo.num_envs == PRESETS["paper"].ppo.num_envs
    main(["train", "--network", "entity", "--set", "ppo.combiner=attention", "--out", str(tmp_path / "e")])
    assert got["cfg"].ppo.network == "entity" and got["cfg"].ppo.combiner == "attention"
    main(["train", "--sense", "8,all,2", "--out", str(tmp_path / "s")])
    env = got["cfg"].env
    assert (env.observed_pursuers, env.observed_obstacles, env.observed_evaders) == (8, None, 2)
    with pytest.raises(SystemExit):
        main(["train", "--sense", "8,2", "--out", str(tmp_path / "s2")])
    assert "three counts P,O,E" in capsys.readouterr().err
    assert main(["train", "--method", "qmix", "--network", "entity", "--out", str(tmp_path / "q")]) == 2
    assert "qmix has its own networks" in capsys.readouterr().err
    for item, message in [("env.capture_radius=0.3", "frozen"), ("ppo.compute_dtype=float16", "compute_dtype"),
                          ("ppo.combiner=sum", "combiner")]:
        assert main(["train", "--out", str(tmp_path / "b"), "--set", item]) == 2
        err = capsys.readouterr().err
        assert "--set" in err and message in err
    assert not (tmp_path / "b").exists()


def test_bad_scene_and_checkpoint_exit_2(tmp_path, capsys):
    assert main(["eval", "--method", "apf", "--scene", str(tmp_path / "nope.xml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["eval", "--checkpoint", str(tmp_path)]) == 2
    assert "no config.json" in capsys.readouterr().err


def test_batched_mjx_rollout_does_not_deadlock():
    """jaxlib 0.10.0 and 0.10.2 hang on 2 cores in batch-parallel LAPACK factorisations
    that MJX calls, from batch ~2048. The default env's constraint solver (Newton) factors
    its Hessian in every iteration of every substep: now in plain JAX
    (`physics.cholesky_solve`), before by a batched LAPACK Cholesky, which scenes that need
    `mjx.step` still call. This test runs the default env at that batch: two dispatches of a
    4096-env rollout without waiting in between, in a subprocess with a deadline, so a hang
    in whatever it calls fails instead of stalling CI, and it checks that the program
    factors by one of the two, so that a third way gets a test of its own. Seen with the
    earlier env's dense factorisation: under jaxlib 0.10.2 the subprocess was still blocked
    after 240 s; under 0.9.2 it finished in about 30 s on 2 busy cores."""
    code = textwrap.dedent("""
        import jax, jax.numpy as jnp
        from mjx_pursuit.env.config import EnvConfig
        from mjx_pursuit.env.pursuit import PursuitEnv
        env = PursuitEnv(EnvConfig(), check_placement=False)
        states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4096))
        run = jax.jit(lambda s: jax.lax.scan(
            lambda s, _: (jax.vmap(env.step)(s, jnp.ones((4096, env.n_agents), jnp.int32)), None),
            s, None, length=3)[0])
        lowered = run.lower(states)
        text = lowered.as_text().lower()  # the lowered program names its LAPACK calls
        run = lowered.compile()
        a = run(states)
        b = run(a)  # dispatched before a is waited on
        jax.block_until_ready(b)
        written_out = env.physics.constant_stages and env.physics.loop_gradient
        assert "potrf" in text or written_out, "the env factors by neither LAPACK nor physics.cholesky_solve"
        print("ok", jax.__version__, "LAPACK" if "potrf" in text else "written out")
    """)
    try:
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # as users run it (conftest lowers -O)
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False,
                              env=env)
    except subprocess.TimeoutExpired:
        pytest.fail("a batched mjx rollout did not finish in 300 s: the jaxlib CPU deadlock (see README)")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "ok" in proc.stdout
