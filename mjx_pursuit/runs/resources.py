"""Memory checked before a command allocates or writes anything: the seeds and envs of a
run, the episodes of an evaluation, the episodes and frames of a render are bounded by
what this machine can hold, and a request that cannot fit is refused in one line naming
the limit and the largest value that fits.

The need is estimated in well under a second, without compiling:
- the train state of one seed exactly, from its shapes (`jax.eval_shape`): parameters,
  optimiser states, the env batch, replay buffers;
- the working memory of the compiled programs (a rollout and its activations, the
  demonstrations, evaluation episodes) from costs per env step, in units of one env's
  state (`EnvState` bytes, which grow with the scene's bodies and obstacles), measured
  once from the programs' memory analysis (`compiled.memory_analysis()`,
  docs/performance.md "Memory"). A learner or pretraining states its own cost in its
  registry record (`work_bytes`); one that does not gets the least measured here.
Seeds are vmapped, so S seeds need S times one seed's memory.

Available memory: an accelerator's pool (`Device.memory_stats()`: bytes_limit less
bytes_in_use); on a CPU the host's (MemAvailable of /proc/meminfo, within the cgroup's
memory.max). A request fits when it needs at most `HEADROOM` of that: XLA's runtime and
the compiler need some too. An estimate can be short of the truth; what it lets through
and still does not fit ends in XLA's out-of-memory error, which `out_of_memory` tells
apart so that the command line reports it in one line too.

Only the standard library is imported at the top, so the command line can use
`out_of_memory` without importing JAX.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

HEADROOM = 0.9
"""A request fits when it needs at most this fraction of the available memory."""
ROLLOUT_WORK = 2.3
"""A learner iteration's working memory per env step of its rollout, in units of one env's
state, for a learner whose record states none: the least measured (QMIX, MADDPG)."""
EVAL_WORK = 0.6
"""Evaluation's working memory per env step of its episodes (max_steps each), in units of
one env's state: entity networks' (MLPs' is about half)."""
EVAL_HOST_BYTES_PER_EPISODE = 128
"""An evaluation's per-episode results and reset key, gathered and concatenated."""
RECORD_COPIES = 3
"""A render holds each recorded frame of the bodies three times: on the device, fetched
to the host, and in its `Episode`."""


class ResourceError(ValueError):
    """A request this machine cannot hold; the message names the limit and what fits."""


# ---------------------------------------------------------------------- what is there
def host_available() -> int:
    """Bytes of host memory available now: MemAvailable, within the cgroup's limit."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (OSError, ValueError, AttributeError):
            avail = 2**63
    for limit, usage in (("memory.max", "memory.current"),  # cgroup v2, then v1
                         ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes")):
        try:
            cap = Path("/sys/fs/cgroup", limit).read_text().strip()
            used = int(Path("/sys/fs/cgroup", usage).read_text().strip())
        except (OSError, ValueError):
            continue
        if cap.isdigit():
            avail = min(avail, max(0, int(cap) - used))
        break
    return avail


def available(devices=None) -> tuple[int, str]:
    """(bytes, what they are) where programs run: the least free of `devices` (default: the
    first local device) on an accelerator, the host's memory on a CPU."""
    import jax

    devices = list(devices or jax.local_devices()[:1])
    if devices[0].platform != "cpu":
        stats = [d.memory_stats() or {} for d in devices]
        if all("bytes_limit" in s for s in stats):
            free = min(s["bytes_limit"] - s.get("bytes_in_use", 0) for s in stats)
            return free, f"{devices[0].platform.upper()} memory ({devices[0].device_kind})"
    return host_available(), "host memory"


def fmt_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} EiB"  # unreachable


def tree_bytes(tree) -> int:
    """Bytes of the arrays (or abstract arrays) of a pytree."""
    import jax

    return sum(math.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(tree))


def env_bytes(env) -> int:
    """Bytes of one env's state (`EnvState`): the unit of the per-env-step costs."""
    import jax
    import jax.numpy as jnp

    return tree_bytes(jax.eval_shape(env.reset, jax.ShapeDtypeStruct((2,), jnp.uint32)))


def _largest(need: Callable[[int], float], budget: float, hi: int) -> int:
    """The largest v in [0, hi] with need(v) <= budget, for need increasing in v."""
    if need(hi) <= budget:
        return hi
    lo = 0
    while lo < hi:
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if need(mid) <= budget else (lo, mid - 1)
    return lo


def _refuse(what: str, need: float, avail: int, where: str, fit: str) -> None:
    raise ResourceError(f"{what} need about {fmt_bytes(need)} of memory; this machine has {fmt_bytes(avail)} of "
                        f"{where} free, of which a command may take {HEADROOM:.0%}: {fit}")


# ---------------------------------------------------------------------- training
class SeedNeed(NamedTuple):
    """What one seed of a run needs, in bytes."""

    fixed: float  # the train state but its envs: parameters, optimiser states, replay buffers
    env: float  # one env's state, of which the train state holds num_envs
    iteration: float  # the learner iteration's working memory
    pretraining: float  # the pretraining program's
    evaluation: float  # the largest evaluation's


def seed_need(cfg, env, state) -> SeedNeed:
    """One seed's need of a run of `cfg` (TrainConfig) on `env`; `state` is the abstract
    TrainState of one seed (`jax.eval_shape`), so its part is exact."""
    learner, algo = cfg.learner, cfg.algo
    unit = tree_bytes(state.env_states) / algo.num_envs
    if learner.work_bytes is not None:
        iteration = learner.work_bytes(algo, unit)
    else:
        iteration = algo.num_envs * getattr(algo, "rollout_steps", 1) * ROLLOUT_WORK * unit
    pre = cfg.pretraining
    pretraining = 0.0 if pre.work_bytes is None else pre.work_bytes(env, cfg.pretrain_config, unit,
                                                                     getattr(algo, "network", None))
    evaluation = max(cfg.eval_episodes, cfg.final_eval_episodes) * env.config.max_steps * EVAL_WORK * unit
    return SeedNeed(tree_bytes(state) - unit * algo.num_envs, unit, iteration, pretraining, evaluation)


def check_train(cfg, env, state) -> None:
    """Raise ResourceError unless a run of `cfg` (TrainConfig) fits: `cfg.seeds` times one
    seed's train state (`state`: the abstract TrainState of one seed) and the largest
    working memory of its programs (`seed_need`). The message names the seeds, and the
    learner's num_envs, that fit."""
    one = seed_need(cfg, env, state)
    field, n, devices = f"{cfg.learner.config_field}.num_envs", cfg.algo.num_envs, cfg.devices
    avail, where = available(_devices(devices))
    # An accelerator holds its share of the sharded env batch; CPU devices share the host's memory.
    share = devices if devices > 1 and where != "host memory" else 1

    def need(seeds: int, m: int) -> float:  # with num_envs m: the state, and the largest program's work
        return seeds * (one.fixed + m * one.env + max(one.iteration * m / n, one.pretraining, one.evaluation)) / share

    budget = HEADROOM * avail
    if need(cfg.seeds, n) <= budget:
        return
    parts = {"the train state": one.fixed + n * one.env, "the training iteration": one.iteration,
             "the pretraining": one.pretraining, "an evaluation": one.evaluation}
    most = max(parts, key=parts.get)
    seeds = _largest(lambda s: need(s, n), budget, cfg.seeds)
    envs = _largest(lambda m: need(cfg.seeds, m), budget, n)
    options = []
    if seeds:
        options.append(f"at most {seeds} seed{'s' if seeds > 1 else ''} fit with {field}={n}")
    if envs:
        options.append(f"{field} up to {envs} fits with {cfg.seeds} seed{'s' if cfg.seeds > 1 else ''}")
    if not options:  # what one seed of one env needs: its parameters and buffers, demonstrations, evaluations
        parts = {"the train state": one.fixed, "the pretraining": one.pretraining, "an evaluation": one.evaluation}
        big = max(parts, key=parts.get)
        lower = {"the pretraining": f"{cfg.pretraining.config_field}.num_envs",
                 "an evaluation": "eval_episodes and final_eval_episodes"}.get(big, "the network or the replay buffer")
        options.append(f"not even one seed with {field}=1 fits, {big} needing the most: lower {lower}")
    _refuse(f"{cfg.seeds} seed{'s' if cfg.seeds > 1 else ''} with {field}={n} (most of it {most})",
            need(cfg.seeds, n), avail, where, " or ".join(options))


def _devices(count: int):
    import jax

    return jax.local_devices()[:count]


# ---------------------------------------------------------------------- evaluation and rendering
def check_eval(env, episodes: int, batch: int) -> None:
    """Raise ResourceError unless evaluating `episodes` episodes, `batch` at a time, fits."""
    unit = env_bytes(env)
    avail, where = available()

    def need(e: int) -> float:
        return e * EVAL_HOST_BYTES_PER_EPISODE + min(batch, e) * env.config.max_steps * EVAL_WORK * unit

    if need(episodes) <= HEADROOM * avail:
        return
    most = _largest(need, HEADROOM * avail, episodes)
    _refuse(f"--episodes {episodes}", need(episodes), avail, where, f"at most {most} episodes fit")


def check_render(env, episodes: int, policies: int, width: int, height: int) -> None:
    """Raise ResourceError unless rendering `episodes` episodes of `policies` policies fits:
    every episode's recorded frames (one program per policy, kept for all), and one
    episode's video frames of every policy and their side-by-side comparison at once."""
    unit = env_bytes(env)
    steps = env.config.max_steps
    bodies = len(env.layout.body_names)
    record = bodies * 2 * 2 * 4 + 5 * 4  # pos and vel [bodies, 2] float32; done, captured, counts, reward
    per_episode = steps * EVAL_WORK * unit + policies * RECORD_COPIES * (steps + 1) * record
    copies = policies * (3 if policies > 1 else 2)  # the videos, their padded copies, the comparison's panels
    frames = copies * (steps + 1) * height * width * 3
    avail, where = available()
    budget = HEADROOM * avail
    if frames > budget:
        _refuse(f"the video frames of one episode ({policies} {'policies' if policies > 1 else 'policy'}, "
                f"{steps + 1} frames of {width}x{height})", frames, avail, where,
                "render fewer policies side by side")

    def need(e: int) -> float:
        return frames + e * per_episode

    if need(episodes) <= budget:
        return
    most = _largest(need, budget, episodes)
    _refuse(f"--episodes {episodes} of {policies} {'policies' if policies > 1 else 'policy'}", need(episodes),
            avail, where, f"at most {most} episodes fit")


# ---------------------------------------------------------------------- out of memory after all
def out_of_memory(e: BaseException) -> bool:
    """Whether `e` is XLA's out-of-memory error (RESOURCE_EXHAUSTED from the runtime), or
    Python's."""
    xla = type(e).__name__ in ("JaxRuntimeError", "XlaRuntimeError") and "RESOURCE_EXHAUSTED" in str(e)
    return xla or isinstance(e, MemoryError)


def out_of_memory_error(e: BaseException, command: str) -> ResourceError:
    """A one-line ResourceError for XLA's out-of-memory error `e` in `command`, saying what
    to lower; `e`'s notes go with it."""
    first = (str(e).strip().splitlines() or [type(e).__name__])[0]
    fewer = {"train": "train fewer seeds (--seeds) or envs (--set ppo.num_envs=N, or the learner's num_envs)",
             "study": "train fewer seeds (--seeds) or envs (ppo.num_envs=N in the --arm)",
             "table2": "train fewer seeds (--seeds)"}.get(command, "ask for fewer --episodes")
    err = ResourceError(f"out of memory ({first[:200]}); {fewer}")
    for note in getattr(e, "__notes__", ()):
        err.add_note(note)
    return err
