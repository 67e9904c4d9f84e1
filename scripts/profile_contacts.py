"""What contacts cost in the env's physics substep, piece by piece and by setting.

Times one physics substep (vmapped over --batch envs, one compiled `lax.scan` of --steps
substeps) and its pieces on JAX's default device: `mjx.step` in full; the substep the env
runs (`Physics.substep`: the stages that can change only); and, apart, kinematics,
collision detection, constraint assembly and the constraint solver. Then the env's substep
under other settings of the scene: solver iterations, line-search iterations, CG instead of
Newton, and pyramidal friction (condim 3) instead of frictionless contacts; and each of
EnvConfig's PHYSICS_VARIANTS, per substep and per env step (its substeps); and the env's
substep with the solver in fixed rounds (mjx_substep="rounds", and "fused"). States are
bodies spread at random among the obstacles, many in contact. A substep timed alone hands
all of MJX's data on, so everything it computes is kept; the env's control step
(`Physics.move`, timed per substep too) hands on only the state, so XLA drops what the
state does not depend on: `--kernels-of move` traces that.

    python scripts/profile_contacts.py [--batch 65536] [--steps 20] [--kernels K]
                                       [--kernels-of substep|move] [--physics-variant V]
                                       [--mjx-substep auto|rounds|fused]
                                       [--out outputs/profile_contacts.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import benchlib  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from mjx_pursuit.env.config import PHYSICS_VARIANTS, EnvConfig  # noqa: E402
from mjx_pursuit.env.physics import mjx  # noqa: E402  (imported there with its chatter hidden)
from mjx_pursuit.env.pursuit import PursuitEnv  # noqa: E402


def _keys():
    """The keys of the bodies' starts, velocities and accelerations (or controls)."""
    return jax.random.split(jax.random.PRNGKey(0), 3)


def bodies(env: PursuitEnv, batch: int):
    """(pos, vel, accel, obstacles) [batch] of bodies and obstacles at random, a third of
    the bodies in contact: what `Physics.move` takes."""
    k1, k2, k3 = _keys()
    start = jax.vmap(env.reset)(jax.random.split(k1, batch))
    pos = start.pos.at[:, 0].set(start.obstacles[:, 0, :2] + 0.13 * jnp.array([1.0, 0.0]))  # pursuer 0 on obstacle 0
    vel = jax.random.uniform(k2, pos.shape, minval=-1, maxval=1)
    return pos, vel, jax.random.uniform(k3, pos.shape, minval=-2, maxval=2), start.obstacles


def states(env: PursuitEnv, batch: int, physics=None):
    """MJX data [batch] of `bodies`, as `physics` (default: the env's) holds them, with
    controls at random."""
    pos, vel, _, obstacles = bodies(env, batch)
    d = jax.vmap((physics or env.physics).data)(pos, vel, obstacles)
    ctrl = jax.random.uniform(_keys()[2], d.ctrl.shape, minval=-2, maxval=2)
    return d.replace(ctrl=ctrl)


def control_step(physics):
    """`physics.move` as a function of (pos, vel, accel, obstacles) to the same, for
    `scanned`: the env's control step, its substeps handing on the state alone."""
    def step(c):
        pos, vel, accel, obstacles = c
        return (*physics.move(pos, vel, accel, obstacles), accel, obstacles)
    return step


def scanned(fn, steps: int):
    """`fn` vmapped and applied `steps` times in one `lax.scan`, jitted."""
    return jax.jit(lambda d: jax.lax.scan(lambda d, _: (jax.vmap(fn)(d), None), d, None, length=steps)[0])


def time_fn(fn, d, steps: int, repeats: int = 3) -> dict:
    """Best seconds per substep-call over `repeats` calls of a scan of `steps` applications."""
    run = scanned(fn, steps)
    t0 = time.perf_counter()
    compiled = run.lower(d).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(d))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(d))
        times.append(time.perf_counter() - t0)
    return {"compile_s": compile_s, "best_s": min(times), "per_substep_s": min(times) / steps}


def kernels(fn, d, steps: int, top: int, trace_dir: str) -> dict:
    """The kernels (on a CPU: XLA's ops) that took the most time in one traced call of
    `scanned(fn, steps)`, summed by name (`benchlib.trace_summary`), each with the shape
    and JAX op it computes (`benchlib.hlo_op`). On a CPU a `while` row holds the ops of
    its body too."""
    compiled = scanned(fn, steps).lower(d).compile()
    jax.block_until_ready(compiled(d))
    with jax.profiler.trace(trace_dir):
        jax.block_until_ready(compiled(d))
    summary = benchlib.trace_summary(trace_dir, top)
    hlo = compiled.as_text()
    for row in summary["top"]:
        row.update(benchlib.hlo_op(hlo, row["name"]))
    return summary


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=65536 if jax.default_backend() == "gpu" else 1024)
    p.add_argument("--steps", type=int, default=20, help="substeps per timed call")
    p.add_argument("--scene", default=None)
    p.add_argument("--physics-variant", default="scene", choices=tuple(PHYSICS_VARIANTS),
                   help="the env's physics (EnvConfig.physics_variant) that is profiled")
    p.add_argument("--mjx-substep", default="auto", choices=("auto", "rounds", "fused"),
                   help="the env's substep (EnvConfig.mjx_substep), for --kernels above all")
    p.add_argument("--kernels", type=int, default=0, metavar="K",
                   help="also trace the env substep and report its K costliest kernels, then stop")
    p.add_argument("--kernels-of", default="substep", choices=("substep", "move"),
                   help="--kernels traces a substep alone (all data handed on) or the env's control step")
    p.add_argument("--trace-dir", default="outputs/profile_contacts_trace")
    p.add_argument("--out", default="outputs/profile_contacts.json")
    args = p.parse_args(argv)
    env = PursuitEnv(EnvConfig(scene=args.scene, physics_variant=args.physics_variant, mjx_substep=args.mjx_substep),
                     check_placement=False)
    physics = env.physics
    m, stage = physics.mjx_model, physics.stages()
    kinematics, collision = stage["smooth.kinematics"], stage["collision_driver.collision"]
    d = jax.block_until_ready(states(env, args.batch))
    after_collision = jax.jit(jax.vmap(lambda d: collision(m, kinematics(m, d))))(d)
    after_constraint = jax.jit(jax.vmap(lambda d: stage["constraint.make_constraint"](m, d)))(after_collision)
    pieces = {
        "mjx.step": lambda d: mjx.step(m, d),
        "env substep": physics.substep,
        "kinematics": lambda d: kinematics(m, d),
        "kinematics by MJX": lambda d: mjx.kinematics(m, d),
        "kinematics + collision": lambda d: collision(m, kinematics(m, d)),
    }
    report = {"device": str(jax.devices()[0].device_kind), "backend": jax.default_backend(), "jax": jax.__version__,
              "batch": args.batch, "steps": args.steps, "contacts": physics.contact_pairs,
              "physics_variant": args.physics_variant, "mjx_substep": args.mjx_substep,
              "substeps_per_env_step": physics.n_substeps, "pieces": {}, "variants": {}, "physics_variants": {}}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def record(table, name, res):
        report[table][name] = res
        print(f"{table:8s} {name:36s} {res['per_substep_s'] * 1e9 / args.batch:9.2f} ns per env-substep "
              f"(compile {res['compile_s']:.1f} s)", flush=True)
        out.write_text(json.dumps(report, indent=2))

    start = jax.block_until_ready(bodies(env, args.batch))
    if args.kernels:
        of = (physics.substep, d) if args.kernels_of == "substep" else (control_step(physics), start)
        report["kernels"] = got = kernels(*of, args.steps, args.kernels, args.trace_dir)
        report["kernels_of"] = args.kernels_of
        out.write_text(json.dumps(report, indent=2))
        substeps = args.steps * (1 if args.kernels_of == "substep" else physics.n_substeps)
        for row in got["top"]:
            print(f"{row['ms'] / substeps:8.3f} ms per substep {row['count'] // substeps:>3}x  {row['name']:<32} "
                  f"{row.get('shape', ''):<26} {row.get('op', '')[-70:]}")
        print(f"wrote {out}")
        return
    for how, label in (("rounds", "solver in rounds"), ("fused", "solver in rounds, Cholesky in JAX")):
        other = PursuitEnv(dataclasses.replace(env.config, mjx_substep=how), check_placement=False).physics
        pieces[f"env substep, {label}"] = other.substep
    for name, fn in pieces.items():
        record("pieces", name, time_fn(fn, d, args.steps))
    res = time_fn(control_step(physics), start, args.steps)
    res["per_substep_s"] /= physics.n_substeps
    record("pieces", "env control step (Physics.move), per substep", res)
    record("pieces", "constraint assembly", time_fn(lambda d: stage["constraint.make_constraint"](m, d),
                                                    after_collision, args.steps))
    record("pieces", "solver", time_fn(lambda d: stage["solver.solve"](m, d), after_constraint, args.steps))
    variants = {
        "newton 1 iteration, 1 line search": dict(iterations=1, ls_iterations=1),
        "newton 3, 3 (the scene's)": {},
        "newton 3, 1 line search": dict(ls_iterations=1),
        "newton 6, 6": dict(iterations=6, ls_iterations=6),
        "cg 3, 3": dict(solver="cg"),
        "cg 6, 3": dict(solver="cg", iterations=6),
        "condim 3 (friction)": dict(condim=3),
    }
    def held(variant):
        """The states as `variant` holds them: d where its data has d's shapes (a contact
        budget or friction changes the contacts' and rows' counts)."""
        (mine, tree), (theirs, their_tree) = (jax.tree_util.tree_flatten(p.template) for p in (variant, physics))
        same = tree == their_tree and all(jnp.shape(a) == jnp.shape(b) for a, b in zip(mine, theirs, strict=True))
        return d if same else jax.block_until_ready(states(env, args.batch, variant))

    for name, opt in variants.items():
        variant = physics.with_options(**opt)
        record("variants", name, time_fn(variant.substep, held(variant), args.steps))
    for name, settings in PHYSICS_VARIANTS.items():  # per env step: the variants differ in substeps
        variant = physics.with_options(**settings)
        res = time_fn(variant.substep, held(variant), args.steps)
        res["per_env_step_s"] = res["per_substep_s"] * variant.n_substeps
        record("physics_variants", name, res)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
