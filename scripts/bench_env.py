"""Env-steps per second of the full pursuit env step: MJX with contacts against the
pass-through reference in plain JAX.

--physics names: mjx (the env as it runs: MJX substeps with contacts, skipping the stages
whose results cannot change; EnvConfig.mjx_substep="auto"), mjx_step (`mjx.step` per
substep, mjx_substep="step"), mjx_rounds (no loop over substeps or Newton iterations,
mjx_substep="rounds"), mjx_fused (as rounds, the Newton Hessian factorised in plain JAX),
mjx_<variant> (the env under one of EnvConfig's PHYSICS_VARIANTS: mjx_ls1, mjx_contacts12,
...; mjx_<variant>_rounds, mjx_<variant>_fused), mjx_warp and mjx_<variant>_warp (MuJoCo Warp
steps the scene, EnvConfig.mjx_impl="warp"; needs warp-lang; variants without a contact
budget), any of these with endings that switch one piece of the substep to another way of
computing the same numbers (`SWITCHES`: _own_rows, _own_acceleration, _own_impedance,
_own_gradient, _own_jacobians, _own_kinematics, _top_k, _full_carry, _ls_out, _all_solved,
_acting_only, _parts2, _parts4, _parts16, _all_rows, _rows8, _rows_kept, _own_collision,
_one_row_by_mjx, _own_loop; e.g. mjx_own_rows, mjx_contacts12_fused_ls_out), pass_through (no contacts, closed-form
kinematics in plain JAX: not the task, the floor of what an env step
costs). The pass-through reference's calls are short: give --steps 100 or more, or a fixed
cost per call weighs on its figure and inflates ratios to it.

Each timed call is one compiled `lax.scan` of `jax.vmap(env.step)` over --steps steps on
--batches envs (physics, evader, observation, reward, collisions, auto-reset), with the
pursuers' actions drawn inside the loop: uniform random actions (the env alone) by
default, or the APF expert's (env plus expert) with --policy apf. Compiled once per
(physics, batch, policy), compile time reported apart (the env traces its step once, so
the first batch's compile time holds that trace and later batches' do not); the state
buffer is donated; the best and the median of --repeats calls are reported. Out-of-memory
at a batch is recorded in the JSON and the larger batches of that (physics, policy) are
skipped. With --interleave the physics at one batch are all compiled first and then timed in
rounds, one call of each per round, and each record holds its per-round ratio to the others
(`benchlib.time_envs_interleaved`): on a CPU whose speed drifts from run to run, ratios
between separate runs are not to be trusted.

    python scripts/bench_env.py [--batches 256,1024,4096] [--steps 100] [--repeats 3]
                                [--physics mjx,mjx_step,pass_through] [--policy random[,apf]] [--interleave]
                                [--out outputs/bench_env.json]

Default batches: CPU 256,1024,4096; GPU 1024,4096,16384,65536,262144. Runs on JAX's
default device (device 0 only). Needs jax, mujoco and mujoco-mjx; not mediapy.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without `pip install -e .`
    sys.path.insert(0, str(ROOT))

import benchlib as bench  # noqa: E402

from mjx_pursuit.env.config import PHYSICS_VARIANTS, EnvConfig  # noqa: E402
from mjx_pursuit.env.pursuit import PursuitEnv  # noqa: E402

PHYSICS = {"mjx": {"physics": "mjx"}, "mjx_step": {"physics": "mjx", "mjx_substep": "step"},
           "mjx_rounds": {"physics": "mjx", "mjx_substep": "rounds"},
           "mjx_fused": {"physics": "mjx", "mjx_substep": "fused"},
           "pass_through": {"physics": "pass_through"},
           **{f"mjx_{v}{tail}": {"physics": "mjx", "physics_variant": v, **extra} for v in PHYSICS_VARIANTS
              if v != "scene" for tail, extra in (("", {}), ("_rounds", {"mjx_substep": "rounds"}),
                                                  ("_fused", {"mjx_substep": "fused"}))},
           "mjx_warp": {"physics": "mjx", "mjx_impl": "warp"},
           **{f"mjx_{v}_warp": {"physics": "mjx", "physics_variant": v, "mjx_impl": "warp"} for v in PHYSICS_VARIANTS
              if v != "scene" and "max_contacts" not in PHYSICS_VARIANTS[v]}}
"""--physics name -> EnvConfig fields; mjx_<variant> is the env under a PHYSICS_VARIANTS entry,
a `_rounds` or `_fused` ending its substeps with that mjx_substep, a `_warp` ending on MuJoCo
Warp (EnvConfig.mjx_impl 'warp', its pool of contacts sized for the batch timed)."""
SWITCHES = {"_own_rows": ("normal_rows", False), "_own_acceleration": ("constant_mass", False),
            "_ls_out": ("written_out_line_search", True), "_top_k": ("rank_selection", False),
            "_full_carry": ("state_carry", False), "_own_gradient": ("loop_gradient", False),
            "_own_impedance": ("constant_solimp", False), "_own_jacobians": ("constant_jacobians", False),
            "_own_kinematics": ("closed_kinematics", False), "_all_solved": ("acting_rows_only", False),
            "_acting_only": ("acting_rows_only", True), "_parts2": ("acting_part", 0.5),
            "_parts4": ("acting_part", 0.25), "_parts16": ("acting_part", 0.0625),
            "_all_rows": ("acting_rows_kept", None), "_rows8": ("acting_rows_kept", 8),
            "_rows_kept": ("acting_rows_kept_off_cpu", True),
            "_own_collision": ("planar_collision", False), "_one_row_by_mjx": ("one_row_closed_form", False),
            "_own_loop": ("fused_off_cpu", False)}
"""A --physics name's endings that set a `Physics` switch (attribute, value), each the same
numbers computed another way: `_own_rows` the frictionless contact rows by MJX's own
function (`normal_rows` off), `_own_acceleration` the smooth acceleration by MJX's
(`constant_mass` off), `_ls_out` the line search's loop written out too, after a physics in
rounds or fused (`written_out_line_search`), `_top_k` the contact budget's nearest contacts
by `jax.lax.top_k` (`rank_selection` off), `_full_carry` all of MJX's data handed from
substep to substep (`state_carry` off), `_own_gradient` Newton's step in MJX's own loop by
MJX's function (`loop_gradient` off), `_own_impedance` the rows' impedance by MJX's
(`constant_solimp` off), `_own_jacobians` the rows' point Jacobians by MJX's per contact
(`constant_jacobians` off), `_own_kinematics` kinematics by MJX's (`closed_kinematics`
off), `_all_solved` the constraint solve run in every env, not only where rows can act
(`acting_rows_only` off; on by default on the CPU, and elsewhere from parts of 8,192
envs), `_acting_only` only where they can at any batch (on), `_parts2`, `_parts4`,
`_parts16` their solve in halves, quarters or sixteenths of the batch at a time
(`acting_part`; default eighths), `_all_rows` an acting env solved with all its rows, not
only the 4 that can act (`acting_rows_kept` None), `_rows8` with 8, `_rows_kept` on the 4
off the CPU too (`acting_rows_kept_off_cpu`; on the CPU they are already), `_own_collision` the
contacts by MJX's own collision functions, not the planar ones (`planar_collision` off),
`_one_row_by_mjx` an env with one row that can act solved by MJX's solve, not in closed
form (`one_row_closed_form` off), `_own_loop` the solve in MJX's own loop off the CPU too,
not fused with its line search written out (`fused_off_cpu` off)."""


def physics_name(name: str) -> tuple[dict, dict] | None:
    """A --physics name's EnvConfig fields and Physics switches, or None if unknown."""
    switches = {}
    while name not in PHYSICS:
        tail = next((t for t in SWITCHES if name.endswith(t)), None)
        if tail is None:
            return None
        attr, value = SWITCHES[tail]
        switches[attr] = value
        name = name.removesuffix(tail)
    if "written_out_line_search" in switches and not name.endswith(("_rounds", "_fused")):
        return None
    return PHYSICS[name], switches


def steps_the_task(name: str) -> bool:
    """Whether `name` is a --physics name whose env steps the task with MJX (not the
    pass-through reference)."""
    named = physics_name(name)
    return named is not None and named[0].get("physics") == "mjx"


def named_env(name: str, **fields) -> PursuitEnv:
    """The env of --physics `name`: its EnvConfig fields, then `fields` (e.g. scene,
    warp_envs; over the name's), its Physics switches set. An unknown name is a ValueError."""
    named = physics_name(name)
    if named is None:
        raise ValueError(f"unknown physics {name!r}")
    env = PursuitEnv(EnvConfig(**{**named[0], **fields}), check_placement=False)
    for attr, value in named[1].items():
        setattr(env.physics, attr, value)
    return env


def _csv(kind):
    def parse(text: str):
        items = [kind(x) for x in text.split(",") if x.strip()]
        if not items:
            raise argparse.ArgumentTypeError("empty list")
        return items
    return parse


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batches", type=_csv(int), default=None,
                   help="comma-separated batch sizes (default: CPU 256,1024,4096; "
                        "GPU 1024,4096,16384,65536,262144)")
    p.add_argument("--steps", type=int, default=100, help="scan length (env steps) per timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per configuration")
    p.add_argument("--warmup", type=int, default=1, help="untimed calls after compiling")
    p.add_argument("--physics", type=_csv(str), default=["mjx", "pass_through"],
                   help="comma-separated: " + ",".join(PHYSICS))
    p.add_argument("--policy", type=_csv(str), default=["random"],
                   help="comma-separated: random (env only), apf (env + APF expert)")
    p.add_argument("--interleave", action="store_true",
                   help="compile every --physics at a batch first, then time them in rounds of one call each "
                        "(ratios that hold on a machine whose speed drifts; all programs in memory at once)")
    p.add_argument("--scene", default=None, help="MJCF path (default models/pursuit.xml)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="outputs/bench_env.json")
    args = p.parse_args(argv)
    for ph in args.physics:
        if physics_name(ph) is None:
            p.error(f"--physics: unknown {ph!r} ({', '.join(PHYSICS)}, each name with any of the endings "
                    f"{', '.join(SWITCHES)}; _ls_out only after _rounds or _fused)")
    for po in args.policy:
        if po not in bench.POLICIES:
            p.error(f"--policy: unknown {po!r} ({', '.join(bench.POLICIES)})")
    if args.steps < 1 or args.repeats < 1 or args.warmup < 0:
        p.error("--steps and --repeats must be >= 1, --warmup >= 0")
    if args.batches is not None and min(args.batches) < 1:
        p.error("--batches must be positive")
    return args


def _fmt(x, spec="{:,.0f}"):
    return "-" if x is None else spec.format(x)


def print_table(results: list[dict], rows: list[dict], physics: list[str]) -> None:
    print(flush=True)
    print("env-steps/s (best of repeats; median in parentheses); compile seconds in []", flush=True)
    head = f"{'policy':>7} {'batch':>8}"
    for ph in physics:
        head += f" | {ph + ' steps/s (median)':>28} {'[compile]':>9}"
    if {"mjx", "pass_through"} <= set(physics):
        head += f" | {'mjx/pass':>7}"
    print(head, flush=True)
    print("-" * len(head), flush=True)
    by = {(r["physics"], r["policy"], r["batch"]): r for r in results}
    for row in rows:
        line = f"{row['policy']:>7} {row['batch']:>8}"
        for ph in physics:
            r = by.get((ph, row["policy"], row["batch"]))
            if r is None:
                cell, comp = "-", "-"
            elif r["status"] != "ok":
                cell, comp = r["status"].upper(), "-"
            else:
                cell = f"{r['env_steps_per_s_best']:,.0f} ({r['env_steps_per_s_median']:,.0f})"
                comp = f"[{r['compile_s']:.1f}]"
            line += f" | {cell:>28} {comp:>9}"
        if {"mjx", "pass_through"} <= set(physics):
            ratio = _fmt(row.get("ratio_mjx_over_pass_through"), "{:.4f}")
            if "ratio_per_round_mjx_over_pass_through" in row:
                ratio += f" ({row['ratio_per_round_mjx_over_pass_through']:.4f})"
            line += f" | {ratio:>7}"
        print(line, flush=True)
    print("mjx/pass = mjx env-steps/s divided by pass_through env-steps/s, best calls (below 1: MJX is slower); "
          "with --interleave, in parentheses the median over rounds of the per-round ratio", flush=True)


def main(argv=None) -> dict:
    args = parse_args(argv)
    info = bench.environment_info()
    batches = sorted(args.batches or bench.default_batches(info["backend"]))
    print(f"device: {info['device_kind']} ({info['platform']}, {info['device_count']} device(s), using 1); "
          f"jax {info['jax']} jaxlib {info['jaxlib']} mujoco {info['mujoco']} mjx {info['mujoco_mjx']}",
          flush=True)
    print(f"batches {batches}, steps {args.steps} per call, repeats {args.repeats}, warmup {args.warmup}, "
          f"physics {args.physics}, policy {args.policy} "
          "(random: uniform random actions drawn inside the compiled loop, env only; "
          "apf: APF expert actions, env + expert)", flush=True)

    out_path = Path(args.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "benchmark": "full PursuitEnv.step (physics, evader, observation, reward, auto-reset), "
                     "jit(lax.scan(vmap(env.step))) with the state donated",
        "policy_meaning": {"random": "uniform random pursuer actions drawn inside the compiled loop (env only), "
                                     "auto-reset from a pool of starts drawn once per call, as in training",
                           "random_fresh": "as random, every fresh start built inside the step",
                           "random_noreset": "as random, with the auto-reset switched off (prices the reset)",
                           "apf": "APF expert actions computed inside the compiled loop (env + expert)"},
        **info,
        "batches": batches,
        "steps": args.steps,
        "repeats": args.repeats,
        "warmup": args.warmup,
        "interleaved": args.interleave,
        "physics": args.physics,
        "policies": args.policy,
        "metric": "env_steps_per_s_best (= batch * steps / best call seconds)",
        "ratio": "mjx env-steps/s / jax env-steps/s",
        "results": [],
        "table": [],
        "complete": False,
    }

    def save():
        report["table"] = bench.ratio_table(report["results"])
        if "mjx_step" in args.physics:  # table_step: mjx.step per substep against pass-through
            report["table_step"] = bench.ratio_table(report["results"], num="mjx_step")
        for ph in args.physics:  # table_<variant>: a physics variant against pass-through
            if ph.startswith("mjx_") and ph != "mjx_step":
                report[f"table_{ph[4:]}"] = bench.ratio_table(report["results"], num=ph)
        out_path.write_text(json.dumps(report, indent=2))

    t_start = time.perf_counter()
    built = {}

    def env_at(ph: str, batch: int) -> PursuitEnv:
        """The env of --physics ph, built once; on MuJoCo Warp once per batch, its pool of
        contacts sized for that batch."""
        warp = {"warp_envs": batch} if physics_name(ph)[0].get("mjx_impl") == "warp" else {}
        key = (ph, batch if warp else None)
        if key not in built:
            t0 = time.perf_counter()
            built[key] = env = named_env(ph, scene=args.scene, **warp)
            print(f"built env physics={ph} ({time.perf_counter() - t0:.1f}s): N={env.n_agents} pursuers, "
                  f"M={env.n_obstacles} obstacles, {env.physics.n_substeps} substeps, "
                  f"stages computed once {env.physics.constant_stages}", flush=True)
        return built[key]

    for ph in args.physics:
        if physics_name(ph)[0].get("mjx_impl") != "warp":
            env_at(ph, 0)

    failed = set()  # (physics, policy) that ran out of memory: larger batches are skipped
    def record(rec: dict, ph: str, policy: str, batch: int) -> None:
        """Print one measurement, keep it, and note a (physics, policy) out of memory."""
        rec["physics"] = ph
        where = f"[{ph:>7} {policy:>6} B={batch:>7}]"
        if rec["status"] == "ok":
            rounds = rec.get("ratio_per_round")
            tail = ("; per round " + ", ".join(f"{r:.4f} of {o}" for o, r in rounds.items()) if rounds else "")
            print(f"{where} compile {rec['compile_s']:.1f}s, calls {', '.join(f'{t:.3f}' for t in rec['call_s'])}s "
                  f"-> {rec['env_steps_per_s_best']:,.0f} env-steps/s (best), "
                  f"{rec['env_steps_per_s_median']:,.0f} (median){tail}", flush=True)
        elif rec["status"] == "skipped":
            print(f"{where} skipped (smaller batch ran out of memory)", flush=True)
        else:
            print(f"{where} {rec['status'].upper()}: {rec['error'].splitlines()[0][:300]}", flush=True)
            if rec["status"] == "oom":
                failed.add((ph, policy))
        report["results"].append(rec)

    for batch in batches:
        for policy in args.policy:
            skipped = [ph for ph in args.physics if (ph, policy) in failed]
            for ph in skipped:
                record({"status": "skipped", "policy": policy, "batch": batch,
                        "reason": "a smaller batch ran out of memory"}, ph, policy, batch)
            live = [ph for ph in args.physics if ph not in skipped]
            if args.interleave:
                print(f"[{policy:>6} B={batch:>7}] compiling {', '.join(live)}, then timing in rounds ...", flush=True)
                got = bench.time_envs_interleaved({ph: env_at(ph, batch) for ph in live}, batch, args.steps,
                                                  args.repeats, policy=policy, seed=args.seed, warmup=args.warmup)
                for ph, rec in got.items():
                    record(rec, ph, policy, batch)
                save()
                continue
            for ph in live:
                print(f"[{ph:>7} {policy:>6} B={batch:>7}] compiling and timing ...", flush=True)
                record(bench.safe_time_env(env_at(ph, batch), batch, args.steps, args.repeats, policy=policy,
                                           seed=args.seed, warmup=args.warmup), ph, policy, batch)
                save()

    report["complete"] = True
    report["total_wall_s"] = time.perf_counter() - t_start
    save()
    print_table(report["results"], report["table"], args.physics)
    print(f"wrote {out_path} ({report['total_wall_s']:.0f}s total)", flush=True)
    return report


if __name__ == "__main__":
    main()
