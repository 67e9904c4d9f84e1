"""The benchmark library of the scripts beside it: throughput of the full env step,
env-steps per second of the batched env under `unroll`.

What one timed call runs: `jax.jit` of `unroll` over `steps` control steps of the batched
env on `batch` envs (physics, evader, observation, global state, reward, collisions and
auto-reset). Pursuer actions come from inside the compiled loop, so nothing crosses the
host boundary between steps:

- `policy="random"`: uniform random actions drawn with `jax.random` in the scan (the
  measurement is the env alone, plus one small `randint`), with the auto-reset training
  uses: a pool of `batch` starts drawn once per timed call (= per rollout) that finished
  envs take from (`autoreset`'s `starts`);
- `policy="apf"`: the APF expert's actions (`env.expert_action`), i.e. env plus expert,
  reset as for "random";
- `policy="random_fresh"`: random actions, every fresh start built inside the step (what
  every env pays at every step under vmap);
- `policy="random_noreset"`: random actions on `env.step` without auto-reset, so the
  differences to the two above are the prices of the two resets.

The program is lowered and compiled once per (env, batch, policy) ahead of time, so the
compile time is measured on its own; the state is donated, and every timed call is
closed by `jax.block_until_ready`. Everything runs on JAX's default device (one device;
no sharding). No rendering module (mediapy) is imported here.
"""

from __future__ import annotations

import contextlib
import gc
import glob
import importlib.metadata
import os
import platform
import re
import statistics
import time

import jax
import jax.numpy as jnp
import mujoco

from mjx_pursuit.env.pursuit import PursuitEnv, autoreset
from mjx_pursuit.learning.rollout import policy_act, unroll

POLICIES = ("random", "apf", "random_fresh", "random_noreset")

CPU_BATCHES = (256, 1024, 4096)
GPU_BATCHES = (1024, 4096, 16384, 65536, 262144)


@contextlib.contextmanager
def traced_for(backend: str):
    """Meanwhile `jax.default_backend()` reads `backend`, so the env traced here makes that
    backend's choices (the physics and the observation read it when traced)."""
    own, jax.default_backend = jax.default_backend, lambda: backend
    try:
        yield
    finally:
        jax.default_backend = own


def default_batches(backend: str | None = None) -> tuple[int, ...]:
    """Batch sizes for the backend (`jax.default_backend()` when None)."""
    backend = backend or jax.default_backend()
    return CPU_BATCHES if backend == "cpu" else GPU_BATCHES


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def environment_info() -> dict:
    """Device and software versions, for the JSON's header."""
    import jaxlib
    import mujoco

    dev = jax.devices()[0]
    return {
        "platform": dev.platform,
        "device_kind": dev.device_kind,
        "device_count": jax.device_count(),
        "devices_used": 1,
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "jaxlib": getattr(jaxlib, "__version__", None) or _version("jaxlib"),
        "mujoco": mujoco.__version__,
        "mujoco_mjx": _version("mujoco-mjx"),
        "warp_lang": _version("warp-lang"),
        "python": platform.python_version(),
        "host_cpus": os.cpu_count(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def is_oom(err: BaseException) -> bool:
    """Whether an exception is XLA running out of device (or host) memory."""
    msg = str(err)
    return any(s in msg for s in ("RESOURCE_EXHAUSTED", "Out of memory", "out of memory",
                                  "OOM", "Failed to allocate", "failed to allocate"))


def make_rollout(env: PursuitEnv, batch: int, steps: int, policy: str = "random"):
    """The function timed: (states [B], key) -> (states [B], key) after `steps` steps.
    Not jitted here; `time_env` jits it with the state donated."""
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    expert = jax.vmap(env.expert_action)
    n_agents, n_actions = env.n_agents, env.n_actions

    def act(states, key):
        if policy == "apf":
            return expert(states)
        return jax.random.randint(key, (batch, n_agents), 0, n_actions, dtype=jnp.int32)

    def rollout(states, key):
        key, k_pool, k_steps = jax.random.split(key, 3)
        if policy == "random_noreset":
            step = jax.vmap(env.step)
        else:
            step = jax.vmap(autoreset(env, env.sample_starts(k_pool, batch) if policy != "random_fresh" else None))
        states, _ = unroll(step, policy_act(act), states, jax.random.split(k_steps, steps), lambda *_: None)
        return states, key

    return rollout


def _check_args(batch: int, steps: int, repeats: int, policy: str) -> None:
    if batch < 1 or steps < 1 or repeats < 1:
        raise ValueError("batch, steps and repeats must be >= 1")
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")


def physics_fields(env: PursuitEnv) -> dict:
    """How `env` steps its physics, for a benchmark record."""
    m = env.physics.model.opt
    return {"physics": env.config.physics, "constant_stages": env.physics.constant_stages,
            "mjx_substep": env.config.mjx_substep, "substeps": env.physics.n_substeps,
            "solver": mujoco.mjtSolver(m.solver).name, "iterations": int(m.iterations),
            "ls_iterations": int(m.ls_iterations)}


XLA_ERRORS = (jax.errors.JaxRuntimeError, MemoryError, RuntimeError)
"""What compiling or running a program raises when it cannot (out of memory above all)."""


def error_record(env: PursuitEnv, err: BaseException, policy: str, batch: int, steps: int, repeats: int) -> dict:
    """The record of a measurement that XLA refused: status "oom" or "error", and why."""
    gc.collect()
    return {
        "status": "oom" if isinstance(err, MemoryError) or is_oom(err) else "error",
        **physics_fields(env),
        "policy": policy,
        "batch": batch,
        "steps": steps,
        "repeats": repeats,
        "error": f"{type(err).__name__}: {str(err)[:2000]}",
    }


def prepare_env(env: PursuitEnv, batch: int, steps: int, policy: str = "random", seed: int = 0,
                warmup: int = 1) -> dict:
    """The compiled rollout of `steps` env steps on `batch` envs, its first states and key,
    warmed up by `warmup` untimed calls: what `call_once` times. Raises what XLA raises."""
    _check_args(batch, steps, 1, policy)
    key = jax.random.PRNGKey(seed)
    k_reset, k_run = jax.random.split(key)
    t0 = time.perf_counter()
    reset = jax.jit(jax.vmap(env.reset))
    states = jax.block_until_ready(reset(jax.random.split(k_reset, batch)))
    reset_s = time.perf_counter() - t0
    run = jax.jit(make_rollout(env, batch, steps, policy), donate_argnums=(0,))
    t0 = time.perf_counter()
    compiled = run.lower(states, k_run).compile()
    compile_s = time.perf_counter() - t0
    for _ in range(warmup):
        states, k_run = jax.block_until_ready(compiled(states, k_run))
    return {"env": env, "batch": batch, "steps": steps, "policy": policy, "warmup": warmup, "compiled": compiled,
            "states": states, "key": k_run, "reset_s": reset_s, "compile_s": compile_s, "call_s": []}


def call_once(prep: dict) -> float:
    """One timed call of a `prepare_env` rollout (its states move on); the seconds it took."""
    t0 = time.perf_counter()
    prep["states"], prep["key"] = jax.block_until_ready(prep["compiled"](prep["states"], prep["key"]))
    prep["call_s"].append(time.perf_counter() - t0)
    return prep["call_s"][-1]


def env_record(prep: dict) -> dict:
    """The record of a `prepare_env` rollout's timed calls (and its buffers freed)."""
    env, states, times = prep["env"], prep.pop("states"), prep["call_s"]
    finite = bool(jnp.all(jnp.isfinite(states.pos)))
    episodes_done = int(states.done.sum())  # done flags of the last step only
    del states
    prep.pop("compiled")
    gc.collect()
    best, median = min(times), statistics.median(times)
    work = prep["batch"] * prep["steps"]
    return {
        "status": "ok",
        **physics_fields(env),
        "policy": prep["policy"],
        "batch": prep["batch"],
        "steps": prep["steps"],
        "repeats": len(times),
        "warmup": prep["warmup"],
        "reset_s": prep["reset_s"],  # compile and run of the batched reset
        "compile_s": prep["compile_s"],
        "call_s": times,
        "best_s": best,
        "median_s": median,
        "env_steps_per_s_best": work / best,
        "env_steps_per_s_median": work / median,
        "agent_steps_per_s_best": work * env.n_agents / best,
        "state_finite": finite,
        "done_last_step": episodes_done,
    }


def time_env(env: PursuitEnv, batch: int, steps: int, repeats: int, *, policy: str = "random",
             seed: int = 0, warmup: int = 1) -> dict:
    """Compile and time `steps` env steps on `batch` envs, `repeats` times (after
    `warmup` untimed calls). Returns a dict with compile_s, the per-call times, and
    env-steps/s of the best and the median call (env-steps = batch * steps per call).
    Raises what XLA raises (e.g. out of memory); see `safe_time_env`."""
    _check_args(batch, steps, repeats, policy)
    prep = prepare_env(env, batch, steps, policy, seed, warmup)
    for _ in range(repeats):
        call_once(prep)
    return env_record(prep)


def time_envs_interleaved(envs: dict, batch: int, steps: int, repeats: int, *, policy: str = "random",
                          seed: int = 0, warmup: int = 1) -> dict[str, dict]:
    """`time_env` of each of `envs` (name -> env), all compiled first, then timed in
    rounds, one call of each per round: a machine whose speed drifts between runs (a
    shared CPU) slows every env of a round alike, so their ratios hold where separate
    runs' do not. Each record also holds `ratio_per_round` against every other env: its
    env-steps/s over the other's in each round (the other's call time over its own), the
    median over rounds. An XLA error at compile is returned as that env's record (status
    oom or error)."""
    _check_args(batch, steps, repeats, policy)
    preps, out = {}, {}
    for name, env in envs.items():
        try:
            preps[name] = prepare_env(env, batch, steps, policy, seed, warmup)
        except XLA_ERRORS as err:
            out[name] = error_record(env, err, policy, batch, steps, repeats)
    for _ in range(repeats):
        for prep in preps.values():
            call_once(prep)
    times = {name: list(prep["call_s"]) for name, prep in preps.items()}
    for name, prep in preps.items():
        out[name] = env_record(prep) | {
            "interleaved": True,
            "ratio_per_round": {other: statistics.median(o / t for o, t in zip(times[other], times[name], strict=True))
                                for other in times if other != name}}
    return {name: out[name] for name in envs}


def safe_time_env(env: PursuitEnv, batch: int, steps: int, repeats: int, **kw) -> dict:
    """`time_env`, but an XLA error (out of memory above all) is returned as a record
    with status "oom" or "error" instead of raised."""
    policy = kw.get("policy", "random")
    _check_args(batch, steps, repeats, policy)
    t0 = time.perf_counter()
    try:
        return time_env(env, batch, steps, repeats, **kw)
    except XLA_ERRORS as err:
        return error_record(env, err, policy, batch, steps, repeats) | {"wall_s": time.perf_counter() - t0}


def ratio_table(results: list[dict], num: str = "mjx", den: str = "pass_through",
                metric: str = "env_steps_per_s_best") -> list[dict]:
    """For each (policy, batch) measured ok under both physics: throughputs and their
    ratio num/den (below 1: `num` is slower); timed interleaved, also the median of the
    per-round ratios (`time_envs_interleaved`)."""
    by = {(r["physics"], r["policy"], r["batch"]): r for r in results if r.get("status") == "ok"}
    rows = []
    keys = sorted({(r["policy"], r["batch"]) for r in results}, key=lambda k: (POLICIES.index(k[0]), k[1]))
    for policy, batch in keys:
        a, b = by.get((num, policy, batch)), by.get((den, policy, batch))
        rows.append({
            "policy": policy,
            "batch": batch,
            f"{num}_{metric}": a[metric] if a else None,
            f"{den}_{metric}": b[metric] if b else None,
            f"ratio_{num}_over_{den}": (a[metric] / b[metric]) if a and b else None,
            **({f"ratio_per_round_{num}_over_{den}": a["ratio_per_round"][den]}
               if a and b and den in a.get("ratio_per_round", {}) else {}),
        })
    return rows


def cost_per_env_step(compiled, work: int) -> dict:
    """XLA's cost analysis of a compiled program per env step (`work` env steps per call):
    flops and bytes accessed. XLA counts a loop's body once, whatever its trip count."""
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else (cost or {})
    return {"flops_per_env_step": float(cost.get("flops", 0.0)) / work,
            "bytes_per_env_step": float(cost.get("bytes accessed", 0.0)) / work}


def kernel_kind(name: str) -> str:
    """A rough class of a GPU kernel by its name: matmul, fusion, sort, copy, rng or other."""
    low = name.lower()
    if any(s in low for s in ("gemm", "cutlass", "cublas", "xmma", "nvjet", "dot", "matmul")):
        return "matmul"
    if "sort" in low or "radix" in low:
        return "sort"
    if "copy" in low or "memcpy" in low or "memset" in low or "transpose" in low:
        return "copy"
    if "rng" in low or "threefry" in low or "philox" in low:
        return "rng"
    if "fusion" in low or "reduce" in low or "scatter" in low or "gather" in low or "loop" in low:
        return "fusion"
    return "other"


def hlo_op(hlo_text: str, name: str) -> dict:
    """What the instruction `name` of a compiled module's HLO text computes: its shape and
    the JAX op it came from (empty where the name is not an instruction there)."""
    m = re.search(r"%" + re.escape(name) + r" = (\S+) [\w-]+\((.*)", hlo_text)
    if not m:
        return {}
    op = re.search(r'op_name="([^"]*)"', m.group(2))
    return {"shape": m.group(1), "op": op.group(1) if op else ""}


def trace_summary(trace_dir: str, top: int = 25) -> dict:
    """Sum a `jax.profiler` trace's device events by name: the kernels that took the most
    time, and the time per `kernel_kind`. Reads the newest *.xplane.pb under trace_dir
    with jax.profiler.ProfileData; on a CPU-only trace (no device plane) the host's XLA
    ops are summed instead."""
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True), key=os.path.getmtime)
    if not files:
        raise FileNotFoundError(f"no *.xplane.pb under {trace_dir}: was a jax.profiler trace written there?")
    data = jax.profiler.ProfileData.from_file(files[-1])
    planes = [p for p in data.planes if p.name.startswith("/device:")] or [
        p for p in data.planes if p.name.startswith("/host:CPU")]
    totals: dict[str, list] = {}
    for plane in planes:
        device = plane.name.startswith("/device:")
        for line in plane.lines:
            # GPU: the per-stream lines hold the kernels (others repeat them); CPU: XLA's threads
            if not ("stream" in line.name.lower() if device else line.name.startswith("tf_XLA")):
                continue
            for ev in line.events:
                if ev.name.startswith("ThunkExecutor"):  # CPU: containers of the ops below
                    continue
                t = totals.setdefault(ev.name, [0.0, 0])
                t[0] += ev.duration_ns
                t[1] += 1
    total = sum(t for t, _ in totals.values()) or 1.0
    by_kind: dict[str, float] = {}
    for name, (t, _) in totals.items():
        kind = kernel_kind(name)
        by_kind[kind] = by_kind.get(kind, 0.0) + t
    rows = sorted(totals.items(), key=lambda kv: -kv[1][0])[:top]
    return {
        "file": files[-1],
        "planes": [p.name for p in planes],
        "total_ms": total / 1e6,
        "by_kind_ms": {k: v / 1e6 for k, v in sorted(by_kind.items(), key=lambda kv: -kv[1])},
        "top": [{"name": n[:160], "ms": t / 1e6, "count": c, "share": t / total, "kind": kernel_kind(n)}
                for n, (t, c) in rows],
    }
