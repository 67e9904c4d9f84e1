"""Data-parallel training: the env batch sharded over two (forced) CPU devices gives the
same losses and parameters as one device for the same global batch."""

import subprocess
import sys
import textwrap


def test_two_devices_match_one():
    code = textwrap.dedent("""
        import os
        os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
        import dataclasses, jax, numpy as np
        from mjx_pursuit.env.config import EnvConfig
        from mjx_pursuit.runs.config import PRESETS
        from mjx_pursuit.runs.trainer import Trainer
        assert len(jax.devices()) == 2, jax.devices()
        from mjx_pursuit.algorithms.mappo import PPOConfig
        ppo = PPOConfig(num_envs=16, rollout_steps=8, epochs=1, minibatches=2, updates_per_iteration=1, hidden=(32,),
                        network="mlp")
        import tempfile
        from mjx_pursuit.scene.builder import write_scene
        scene = str(write_scene(tempfile.mkdtemp() + "/tiny.xml", 2, 0))  # cheap to trace and compile
        env = EnvConfig(scene=scene, physics="pass_through", max_steps=20)
        base = PRESETS["smoke"].with_method("mappo").replace(env=env, ppo=ppo)
        out = {}
        for n in (1, 2):
            tr = Trainer(dataclasses.replace(base, devices=n))
            ts, _, _ = tr.pretrain()
            ts = tr.place(ts)
            if n == 2:
                assert len(ts.env_states.pos.sharding.device_set) == 2
            for _ in range(2):
                ts, m = tr.iteration_fn(ts)
            assert len(tr.iteration_fn.compiled) == 1  # the epoch's output is laid out as its input
            out[n] = (jax.device_get(m), jax.device_get(ts.actor_params))
        (m1, p1), (m2, p2) = out[1], out[2]
        for k in ("policy_loss", "value_loss", "entropy", "train_episode_return"):
            np.testing.assert_allclose(m1[k], m2[k], rtol=2e-3, atol=2e-4, err_msg=k)
        for a, b in zip(jax.tree.leaves(p1), jax.tree.leaves(p2)):
            np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4)
        print("ok")
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "ok" in proc.stdout


def test_a_checkpoint_written_on_another_device_restores_here(tmp_path):
    """A checkpoint whose arrays lay on a device this machine lacks (written on cpu:1,
    read where only cpu:0 exists, as a CPU run read on a GPU machine) restores onto this
    machine's device."""
    save = textwrap.dedent(f"""
        import os
        os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
        import jax, jax.numpy as jnp
        from mjx_pursuit.runs.checkpoint import Checkpointer
        from typing import NamedTuple
        class TS(NamedTuple):  # what save reads of a TrainState: a pytree with its actor parameters
            actor_params: dict
        far = jax.devices()[1]
        ck = Checkpointer({str(tmp_path)!r})
        ck.save(1, TS({{"w": jax.device_put(jnp.arange(6.0).reshape(2, 3), far)}}), {{}})
        ck.wait()
    """)
    load = textwrap.dedent(f"""
        import jax, numpy as np
        from mjx_pursuit.runs.checkpoint import Checkpointer
        assert len(jax.devices()) == 1
        got = Checkpointer({str(tmp_path)!r}).restore_actor({{"w": jax.ShapeDtypeStruct((2, 3), np.float32)}})
        np.testing.assert_array_equal(np.asarray(got.params["w"]), np.arange(6.0).reshape(2, 3))
        assert got.params["w"].devices() == {{jax.devices()[0]}}
    """)
    for code in (save, load):
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
