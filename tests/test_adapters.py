"""The env from other frameworks: `mjx_pursuit.make`, JaxMARL's `MultiAgentEnv` and
PettingZoo's `ParallelEnv` (the adapters are optional extras; their tests need them)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_pursuit

# The pass-through physics keeps compiling cheap; the adapters do not depend on it.
PASS = dict(physics="pass_through", max_steps=20)


def test_make_returns_the_env_with_overrides_and_refuses_unknown_names():
    env = mjx_pursuit.make("pursuit", **PASS)
    assert isinstance(env, mjx_pursuit.PursuitEnv) and env.config.max_steps == 20
    with pytest.raises(ValueError, match="unknown env"):
        mjx_pursuit.make("nope")
    with pytest.raises(TypeError):
        mjx_pursuit.make("pursuit", no_such_field=1)


def test_jaxmarl_env_takes_actions_as_jaxmarl_baselines_send_them():
    """JaxMARL's IPPO baseline batchifies the agents' observations into [N * B, ...],
    samples actions [N * B] and unbatchifies them into per-agent [B, 1]; under vmap over
    the envs each agent's action then has shape (1,). The env steps on those exactly as
    on scalars, and refuses an action of two values by name."""
    pytest.importorskip("jaxmarl")
    from mjx_pursuit.adapters.jaxmarl import make_env

    env = make_env(**PASS)
    batch, agents = 4, env.agents

    def batchify(x: dict):  # as JaxMARL's baselines/IPPO/ippo_ff_mpe.py writes it
        return jnp.stack([x[a] for a in agents]).reshape((len(agents) * batch, -1))

    def unbatchify(x):
        x = x.reshape((len(agents), batch, -1))
        return {a: x[i] for i, a in enumerate(agents)}

    def run(key):
        obs, state = jax.vmap(env.reset)(jax.random.split(key, batch))
        flat = batchify(obs)
        assert flat.shape == (len(agents) * batch, env.env.obs_size)
        sampled = jax.random.randint(key, (flat.shape[0],), 0, 9)
        shaped = unbatchify(sampled)
        assert shaped[agents[0]].shape == (batch, 1)
        keys = jax.random.split(key, batch)
        via_baseline = jax.vmap(env.step)(keys, state, shaped)
        via_scalars = jax.vmap(env.step)(keys, state, {a: v[:, 0] for a, v in shaped.items()})
        return via_baseline[1].pos, via_scalars[1].pos, via_baseline[2][agents[0]]

    pos_a, pos_b, reward = jax.device_get(jax.jit(run)(jax.random.PRNGKey(3)))
    np.testing.assert_array_equal(pos_a, pos_b)
    assert reward.shape == (batch,)
    _, state = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="agent_0 must be one discrete action"):
        env.step_env(jax.random.PRNGKey(0), state, {a: jnp.zeros(2, jnp.int32) for a in agents})


def test_jaxmarl_env_jits_vmaps_and_logs_returns_matching_the_env():
    """64 envs under jit and vmap, wrapped in JaxMARL's LogWrapper, 200 steps with
    auto-reset: the returns LogWrapper records are those the env itself totals, and the
    observations are the env's."""
    pytest.importorskip("jaxmarl")
    from jaxmarl.wrappers.baselines import LogWrapper

    from mjx_pursuit.adapters.jaxmarl import make_env

    base = make_env(**PASS)
    env = LogWrapper(base)
    assert base.agents == [f"agent_{i}" for i in range(base.num_agents)]
    assert base.action_space(base.agents[0]).n == 9
    assert base.observation_space(base.agents[0]).shape == (base.env.obs_size,)
    batch, steps = 64, 200

    def run(key):
        k_reset, k_steps, k_act = jax.random.split(key, 3)
        obs, state = jax.vmap(env.reset)(jax.random.split(k_reset, batch))

        def body(carry, k):
            obs, state = carry
            k_a, k_s = jax.random.split(k)
            actions = {a: jax.random.randint(jax.random.fold_in(k_a, i), (batch,), 0, 9)
                       for i, a in enumerate(base.agents)}
            obs2, state2, rewards, dones, infos = jax.vmap(env.step)(jax.random.split(k_s, batch), state, actions)
            out = (rewards[base.agents[0]], dones["__all__"], infos["returned_episode_returns"][:, 0],
                   infos["episode_return"][:, 0], obs2[base.agents[1]], state2.env_state.obs[:, 1],
                   obs2["world_state"][:, 0], state2.env_state.global_state)
            return (obs2, state2), out

        _, out = jax.lax.scan(body, (obs, state), jax.random.split(k_steps, steps))
        return out

    reward, done, logged, own, obs1, state_obs1, world, gstate = jax.device_get(jax.jit(run)(jax.random.PRNGKey(0)))
    assert done.sum() > batch  # every env finished episodes (20 steps each) and was reset
    np.testing.assert_allclose(logged[done], own[done], rtol=1e-5, atol=1e-4)  # LogWrapper's returns = the env's
    # The logged return is the sum of the rewards since the last reset.
    b = int(np.argmax(done.any(axis=0)))
    t = int(np.argmax(done[:, b]))
    np.testing.assert_allclose(logged[t, b], reward[: t + 1, b].sum(), rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(obs1, state_obs1)
    np.testing.assert_array_equal(world, gstate)
    avail = base.get_avail_actions(None)
    assert set(avail) == set(base.agents) and all(bool(v.all()) for v in avail.values())


def test_pettingzoo_env_passes_the_parallel_api_test_and_renders():
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_api_test

    from mjx_pursuit.adapters.pettingzoo import parallel_env

    env = parallel_env(render_mode="rgb_array", **PASS)
    parallel_api_test(env, num_cycles=60)
    obs, infos = env.reset(seed=3)
    again, _ = env.reset(seed=3)
    for a in obs:
        np.testing.assert_array_equal(obs[a], again[a])  # a seed gives the same start
    assert env.state().shape == (env.env.state_size,)
    env.size = (64, 48)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0
    ended = 0
    while env.agents:
        _, rewards, term, trunc, infos = env.step({a: 4 for a in env.agents})
        ended += 1
    a = env.possible_agents[0]
    assert ended <= 20 and (term[a] or trunc[a]) and "episode_return" in infos[a]
    assert isinstance(rewards[a], float) and jnp.isfinite(rewards[a])


@pytest.mark.slow  # about a minute; the jaxmarl adapter's API is checked by the test above
def test_an_ippo_loop_on_the_multiagentenv_api_alone_beats_random():
    """scripts/ippo_jaxmarl.py trains through JaxMARL's API only, on the default scene (the
    task itself), with the smoke preset's budget of 9600 env steps."""
    pytest.importorskip("jaxmarl")
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import ippo_jaxmarl

    out = ippo_jaxmarl.main(["--envs", "64", "--steps", "25", "--updates", "6"])
    assert out["env_steps"] == 9600
    assert out["ippo_success"] > out["random_success"] + 0.05, out


@pytest.mark.slow
def test_the_readme_python_example_runs(capsys):
    """The first Python block of the README's "Use it from your own code" runs as written."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text[text.index("## Use it from your own code"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    exec(compile(code, "README.md", "exec"), {})
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    assert "mean" in printed  # the APF success rate it prints
