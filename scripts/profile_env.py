"""Where the time of one env step goes: each piece of `PursuitEnv.step` timed on its own.

Every row is one compiled `lax.scan` of --steps iterations of one piece under `vmap` on
--batch envs, timed like `scripts/bench_env.py` (compiled ahead, state donated, best of
--repeats calls). XLA's own cost analysis (flops, bytes accessed per env step) and the
number of fusions in the optimised HLO (about the kernels a GPU launches per step) are
printed beside each time, so a piece that is memory- or launch-bound shows as such.

    python scripts/profile_env.py [--batch 65536] [--steps 50] [--repeats 3]
                                  [--out outputs/profile_env.json] [--trace DIR]

Pieces:
  mjx_step         bare `mjx.step` of the scene as the env runs it (RK4, sparse
                   Jacobian, contacts, constraints and gravity disabled), controls
                   changing every step
  mjx_step_dense   the same with the dense Jacobian (MJX's default for small models:
                   a batched Cholesky factorises the mass matrix)
  mjx_step_lean    the same with every pipeline stage the scene does not use also
                   disabled (passive forces, sensors, equality, limits, clamping, ...)
  mjx_step_euler   the same model with the semi-implicit Euler integrator (one forward
                   pass instead of RK4's four; NOT what the env uses: inexact here)
  stage_NAME       one MJX pipeline stage alone (forward, fwd_position, fwd_velocity,
                   fwd_actuation, fwd_acceleration, kinematics, com_pos, crb, factor_m,
                   transmission, com_vel, passive, rne); RK4 runs `forward` four times
  jax_integrate    the closed-form constant-acceleration step (physics="jax")
  observe          the pursuers' observations and the critic's global state
  evader           the evader's flee force and wandering
  reward           collisions, capture and the reward terms
  reset            building one fresh episode start (placement scan), per env
  pool_pick        taking a start from a pool of B starts (the pooled auto-reset)
  env_noreset      the whole `PursuitEnv.step` without auto-reset
  env_pooled       the whole step with the pooled auto-reset training uses (MJX as the
                   env runs it: the actuation and acceleration stages on position and
                   velocity stages computed once, closed-form update; EnvConfig.mjx_integration)
  env_pooled_rk4   env_pooled stepping `mjx.step` (RK4, mjx_integration="model")
  env_fresh        the whole step building each fresh start inside the step
  env_pooled_jax   env_pooled with physics="jax"

--trace DIR also writes a `jax.profiler` trace of env_pooled (view it in TensorBoard /
XProf). The table goes to stdout, everything to --out as JSON.
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402

from mjx_pursuit.env.config import EnvConfig  # noqa: E402
from mjx_pursuit.env.pursuit import PursuitEnv, mjx  # noqa: E402
from mjx_pursuit.runs import bench  # noqa: E402

LEAN_FLAGS = (
    "mjDSBL_CONTACT", "mjDSBL_CONSTRAINT", "mjDSBL_GRAVITY", "mjDSBL_EQUALITY", "mjDSBL_FRICTIONLOSS",
    "mjDSBL_LIMIT", "mjDSBL_SPRING", "mjDSBL_DAMPER", "mjDSBL_CLAMPCTRL", "mjDSBL_WARMSTART",
    "mjDSBL_SENSOR", "mjDSBL_EULERDAMP", "mjDSBL_FILTERPARENT", "mjDSBL_MIDPHASE",
)


STAGES = (mjx.forward, mjx.fwd_position, mjx.fwd_velocity, mjx.fwd_actuation, mjx.fwd_acceleration,
          mjx.kinematics, mjx.com_pos, mjx.crb, mjx.factor_m, mjx.transmission, mjx.com_vel, mjx.passive,
          mjx.rne)


def _mjx_model(env: PursuitEnv, integrator=None, lean=False, jacobian=None):
    m = env.mj_model.__copy__()
    if integrator is not None:
        m.opt.integrator = integrator
    if jacobian is not None:
        m.opt.jacobian = jacobian
    if lean:
        flags = 0
        for name in LEAN_FLAGS:
            flags |= int(getattr(mujoco.mjtDisableBit, name))
        m.opt.disableflags = flags
    return mjx.put_model(m)


def pieces(env: PursuitEnv, env_jax: PursuitEnv, env_rk4: PursuitEnv, batch: int):
    """name -> (init(key) -> carry [B...], body(carry, key) -> carry), both unbatched per env
    except where the piece is inherently batch-level (the pools)."""
    lay, n = env.layout, env.n_agents

    def mjx_piece(model, fn=mjx.step):
        d0 = mjx.forward(model, mjx.make_data(model))

        def init(k):
            return d0

        def body(d, k):
            accel = jax.random.uniform(k, (n + 1, 2), minval=-1.0, maxval=1.0)
            ctrl = d.ctrl.at[lay.ctrl_adr].set(accel * jnp.asarray(lay.ctrl_per_accel))
            if fn is not mjx.step:  # a stage alone: new positions and velocities each call,
                # so XLA cannot hoist it out of the loop as invariant
                jitter = 1e-3 * accel.ravel()[: model.nq]
                d = d.replace(qpos=d.qpos + jitter, qvel=d.qvel - jitter)
            return fn(model, d.replace(ctrl=ctrl))
        return init, body

    def env_piece(e, fn):
        return (lambda k: e.reset(k)), fn

    def integrate(s, k):
        accel = jax.random.uniform(k, (n + 1, 2), minval=-1.0, maxval=1.0)
        pos, vel = env_jax._integrate(s.pos, s.vel, accel)
        return s.replace(pos=pos, vel=vel)

    def observe(s, k):
        pos = s.pos + 1e-3 * jax.random.normal(k, s.pos.shape)
        return s.replace(pos=pos, obs=env.observe(pos, s.vel, s.obstacles),
                         global_state=env.global_state(pos, s.vel, s.obstacles, s.t))

    def evader(s, k):
        a = env.evader_accel(s, s.heading + jax.random.normal(k, ()))
        return s.replace(vel=s.vel.at[n].add(a))

    def reward(s, k):
        pos = s.pos + 1e-3 * jax.random.normal(k, s.pos.shape)
        d = jnp.linalg.norm(pos[:n] - pos[n], axis=-1)
        coll = env.collisions(pos, s.obstacles)
        r = jnp.sum(d) - coll.sum() + jnp.where(jnp.all(d < env.config.capture_radius), 10.0, 0.0)
        return s.replace(pos=pos, reward=r)

    def reset(s, k):
        return env.reset(k)

    def actions(k):
        return jax.random.randint(k, (n,), 0, env.n_actions, dtype=jnp.int32)

    def full(e, mode):
        def body(s, k, starts=None):
            k1, k2 = jax.random.split(k)
            return e.step(s, actions(k1), auto_reset=mode != "noreset", starts=starts)
        return body

    return {
        "mjx_step": mjx_piece(env.mjx_model),
        "mjx_step_dense": mjx_piece(_mjx_model(env, jacobian=mujoco.mjtJacobian.mjJAC_DENSE)),
        "mjx_step_lean": mjx_piece(_mjx_model(env, lean=True)),
        "mjx_step_euler": mjx_piece(_mjx_model(env, integrator=mujoco.mjtIntegrator.mjINT_EULER)),
        **{f"stage_{f.__name__}": mjx_piece(env.mjx_model, f) for f in STAGES},
        "jax_integrate": env_piece(env_jax, integrate),
        "observe": env_piece(env, observe),
        "evader": env_piece(env, evader),
        "reward": env_piece(env, reward),
        "reset": env_piece(env, reset),
        "pool_pick": "pool",
        "env_noreset": env_piece(env, full(env, "noreset")),
        "env_pooled": ("pooled", env, full(env, "pooled")),
        "env_fresh": env_piece(env, full(env, "fresh")),
        "env_pooled_rk4": ("pooled", env_rk4, full(env_rk4, "pooled")),
        "env_pooled_jax": ("pooled", env_jax, full(env_jax, "pooled")),
    }


def make_program(env, spec, batch: int, steps: int, unroll: int = 1):
    """(init(key) -> carry, run(carry, key) -> carry) for one piece."""
    if spec == "pool":
        def pick(s, k, starts):
            i = jax.random.randint(k, (), 0, batch)
            return jax.tree.map(lambda x: x[i], starts).replace(key=k)
        spec = ("pooled", env, lambda s, k, starts: pick(s, k, starts))
    if isinstance(spec, tuple) and spec[0] == "pooled":
        _, e, body = spec

        def run(carry, key):
            k_pool, key = jax.random.split(key)
            starts = e.sample_starts(k_pool, batch)
            step = jax.vmap(functools.partial(body, starts=starts))

            def loop(c, k):
                return step(c, jax.random.split(k, batch)), None
            return jax.lax.scan(loop, carry, jax.random.split(key, steps), unroll=unroll)[0]
        return jax.vmap(e.reset), run
    init, body = spec
    step = jax.vmap(body)

    def run(carry, key):
        def loop(c, k):
            return step(c, jax.random.split(k, batch)), None
        return jax.lax.scan(loop, carry, jax.random.split(key, steps), unroll=unroll)[0]
    return jax.vmap(init), run


def time_piece(env, spec, batch, steps, repeats, unroll=1):
    init, run = make_program(env, spec, batch, steps, unroll)
    key = jax.random.PRNGKey(0)
    carry = jax.block_until_ready(jax.jit(init)(jax.random.split(key, batch)))
    t0 = time.perf_counter()
    compiled = jax.jit(run, donate_argnums=0).lower(carry, key).compile()
    compile_s = time.perf_counter() - t0
    text = compiled.as_text() or ""
    carry = jax.block_until_ready(compiled(carry, key))
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        carry = jax.block_until_ready(compiled(carry, jax.random.PRNGKey(r + 1)))
        times.append(time.perf_counter() - t0)
    best = min(times)
    work = batch * steps
    return {
        "batch": batch, "steps": steps, "compile_s": compile_s, "call_s": times,
        "ns_per_env_step": best / work * 1e9,
        "env_steps_per_s": work / best,
        **bench.cost_per_env_step(compiled, work),
        # Kernels per call, roughly: fusion and custom-call instructions in the optimised HLO.
        "fusions_in_hlo": len(re.findall(r"\sfusion\(", text)),
        "custom_calls_in_hlo": len(re.findall(r"\scustom-call\(", text)),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=None, help="envs (default: GPU 65536, CPU 1024)")
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--only", default=None, help="comma-separated piece names")
    p.add_argument("--unroll", type=int, default=1, help="steps per iteration of the timed lax.scan")
    p.add_argument("--out", default="outputs/profile_env.json")
    p.add_argument("--trace", default=None, help="also write a jax.profiler trace of env_pooled here")
    args = p.parse_args(argv)
    info = bench.environment_info()
    batch = args.batch or (1024 if info["backend"] == "cpu" else 65536)
    env = PursuitEnv(EnvConfig(physics="mjx"), check_placement=False)
    env_jax = PursuitEnv(EnvConfig(physics="jax"), check_placement=False)
    env_rk4 = PursuitEnv(EnvConfig(physics="mjx", mjx_integration="model"), check_placement=False)
    specs = pieces(env, env_jax, env_rk4, batch)
    names = args.only.split(",") if args.only else list(specs)
    unknown = [n for n in names if n not in specs]
    if unknown:
        p.error(f"unknown pieces {unknown}; choose from {list(specs)}")
    print(f"device: {info['device_kind']}; batch {batch}, {args.steps} steps per call, best of {args.repeats}",
          flush=True)
    print(f"{'piece':>15} {'ns/env-step':>12} {'env-steps/s':>14} {'flop/step':>10} {'bytes/step':>11} "
          f"{'fusions':>8} {'compile':>8}", flush=True)
    report = {**info, "batch": batch, "steps": args.steps, "unroll": args.unroll, "pieces": {}}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    for name in names:
        try:
            r = time_piece(env, specs[name], batch, args.steps, args.repeats, args.unroll)
        except Exception as err:  # noqa: BLE001 - an OOM at one piece leaves the others
            r = {"error": f"{type(err).__name__}: {str(err)[:500]}"}
            print(f"{name:>15} ERROR {r['error'][:100]}", flush=True)
        else:
            print(f"{name:>15} {r['ns_per_env_step']:12.2f} {r['env_steps_per_s']:14,.0f} "
                  f"{r['flops_per_env_step']:10.0f} {r['bytes_per_env_step']:11.0f} "
                  f"{r['fusions_in_hlo']:8d} {r['compile_s']:7.1f}s", flush=True)
        report["pieces"][name] = r
        out.write_text(json.dumps(report, indent=2))
    if args.trace:
        init, run = make_program(env, specs["env_pooled"], batch, args.steps)
        carry = jax.jit(init)(jax.random.split(jax.random.PRNGKey(0), batch))
        f = jax.jit(run, donate_argnums=0)
        carry = jax.block_until_ready(f(carry, jax.random.PRNGKey(0)))
        with jax.profiler.trace(args.trace):
            carry = jax.block_until_ready(f(carry, jax.random.PRNGKey(1)))
        print(f"trace written under {args.trace}", flush=True)
    print(f"wrote {out}", flush=True)
    return report


if __name__ == "__main__":
    main()
