"""BCTD: behaviour cloning of an expert with TD value pretraining (paper §4).

The expert (the teacher: the paper's APF unless told, `BCTDConfig.teacher`) is rolled
out in the batched env (compiled). On those trajectories the actor learns the expert's
actions by cross-entropy, and the critic regresses GAE(lambda) targets built from its own
bootstrapped values, recomputed every sweep (gamma 0.95, lambda 0.9). With `td=False`
only the actor is cloned (the APF + MAPPO row).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_pursuit import checks
from mjx_pursuit.env.observation import ObsLayout
from mjx_pursuit.env.pursuit import EnvState, PursuitEnv
from mjx_pursuit.learning import losses, optim
from mjx_pursuit.learning.networks import Actor, Critic
from mjx_pursuit.learning.rollout import Act, Transition, rollout


@dataclasses.dataclass(frozen=True)
class BCTDConfig(checks.Config):
    num_envs: int = 2048
    """Envs the expert is rolled out in."""
    rollout_steps: int = 100
    """Steps per env of expert data (episodes auto-reset inside)."""
    heldout_envs: int = 64
    """Extra envs in the same expert rollout whose states are held out, for accuracy on
    unseen states."""
    sweeps: int = 25
    """Each sweep recomputes the TD targets, then takes `minibatches` gradient steps."""
    minibatches: int = 100
    lr: float = 6e-3
    """Adam's initial learning rate, decayed to 0 over the run by a cosine (the decay
    gives a better held-out accuracy than a constant rate)."""
    gamma: float = 0.95
    gae_lambda: float = 0.9
    max_grad_norm: float = 1.0
    label_smoothing: float = 0.3
    """Share of the BC target spread evenly over all actions. Without it the clone is
    nearly deterministic, and MAPPO, starting from the expert's local minima, barely
    explores; with it the greedy action is still the expert's and the policy keeps entropy
    to explore with (docs/performance.md)."""
    teacher: str = "apf"
    """Who demonstrates: a scripted policy ('apf', the paper's; 'apf_slots', the improved
    APF) or a training run's directory, whose greedy policy demonstrates (`runs/policies`)."""
    teacher_epsilon: float = 0.0
    """The teacher's share of uniformly random actions (its demonstrations hold them): a
    knob on the teacher's quality."""
    filter_success: bool = False
    """Clone only the steps of demonstrated episodes that ended in a capture (the critic
    still fits every step)."""
    bc_weight: float = 1.0
    """Weight of the cloning loss beside the TD loss: 0 pretrains the critic alone and
    leaves the actor as it was initialised, so the teacher's values are learnt but not its
    local minima."""

    def __post_init__(self):
        checks.require_int(self, ["num_envs", "rollout_steps", "heldout_envs", "sweeps", "minibatches"])
        checks.require_positive(self, ["lr", "max_grad_norm"])
        checks.require_in(self, "gamma", 0.0, 1.0)
        checks.require_in(self, "gae_lambda", 0.0, 1.0)
        checks.require_in(self, "label_smoothing", 0.0, 1.0, high_open=True)
        checks.require_in(self, "teacher_epsilon", 0.0, 1.0)
        checks.require_non_negative(self, ["bc_weight"])
        if not isinstance(self.teacher, str) or not self.teacher:
            raise ValueError("BCTDConfig: teacher must be a scripted policy's name or a run directory")
        if (self.num_envs * self.rollout_steps) % self.minibatches:
            raise ValueError("BCTDConfig: num_envs * rollout_steps must be divisible by minibatches")


class ExpertData(NamedTuple):
    tr: Transition  # [T, B, ...]; its actions are the expert's (the behaviour policy was APF)
    last_global_state: jax.Array  # [B, S], the state after the last step


class BCTDResult(NamedTuple):
    actor_params: dict
    critic_params: dict
    value_norm: losses.ValueNorm
    history: dict  # per sweep: bc_loss, bc_accuracy, heldout_accuracy, value_loss  [sweeps]
    expert_episodes: jax.Array  # [] episodes the expert finished in the training data
    expert_successes: jax.Array  # [] of those, the ones that ended in a capture
    demo_env_steps: jax.Array  # [] env steps of the expert rollout (the held-out envs' included)


Teacher = Callable[[EnvState, jax.Array], jax.Array]
"""A demonstrating policy: (states [B], key) -> actions [B, N] int32."""


def apf_teacher(env: PursuitEnv) -> Teacher:
    """The paper's APF expert as a teacher."""
    expert = jax.vmap(env.expert_action)
    return lambda states, key: expert(states)


def with_epsilon(teacher: Teacher, epsilon: float, n_actions: int) -> Teacher:
    """`teacher` taking a uniformly random action at each agent-step with probability epsilon."""
    if not epsilon:
        return teacher

    def act(states, key):
        k_teach, k_coin, k_rand = jax.random.split(key, 3)
        action = teacher(states, k_teach)
        coin = jax.random.uniform(k_coin, action.shape) < epsilon
        return jnp.where(coin, jax.random.randint(k_rand, action.shape, 0, n_actions, jnp.int32), action)

    return act


def collect_expert_data(env: PursuitEnv, num_envs: int, steps: int, key: jax.Array,
                        teacher: Teacher | None = None) -> ExpertData:
    """Roll the teacher (None: the paper's APF) out: num_envs envs for `steps` steps each
    (compiled)."""
    teacher = apf_teacher(env) if teacher is None else teacher
    k_reset, k_roll = jax.random.split(key)
    states = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))
    last, tr = rollout(env, lambda states, key: Act(teacher(states, key)), states, k_roll, steps)
    return ExpertData(tr, last.global_state)


def successful_episodes(tr: Transition) -> jax.Array:
    """[T, B] bool: the step belongs to an episode that ended in a capture within the
    rollout (an episode still running at the rollout's end counts as not)."""
    def body(ends_well, x):
        done, success = x
        ends_well = jnp.where(done, success, ends_well)
        return ends_well, ends_well

    _, out = jax.lax.scan(body, jnp.zeros(tr.done.shape[1:], bool), (tr.done, tr.success), reverse=True)
    return out


def split_heldout(env: PursuitEnv, cfg: BCTDConfig, key: jax.Array,
                  teacher: Teacher | None = None) -> tuple[ExpertData, ExpertData]:
    """One expert rollout of num_envs + heldout_envs envs (one program to compile, not
    two): the first num_envs envs' first rollout_steps steps are the training data, the
    other envs' first max_steps steps (one episode's worth) the held-out data. The two
    sets share no env. (Envs that finish take new starts from one pool per rollout, so a
    held-out env's later episode can share its first state with a training episode;
    its first episode, most of the held-out states, is its own.)"""
    n, steps, held_steps = cfg.num_envs, cfg.rollout_steps, env.config.max_steps
    total = max(steps, held_steps)
    both = collect_expert_data(env, n + cfg.heldout_envs, total, key, teacher)
    tr = both.tr

    def after(k):  # the global state after step k: the next step's input, or the last state
        return both.last_global_state if k == total else tr.global_state[k]

    data = ExpertData(jax.tree.map(lambda x: x[:steps, :n], tr), after(steps)[:n])
    held = ExpertData(jax.tree.map(lambda x: x[:held_steps, n:], tr), after(held_steps)[n:])
    return data, held


def demo_env_steps(env: PursuitEnv, cfg: BCTDConfig) -> int:
    """Env steps of `split_heldout`'s one expert rollout: what the demonstrations cost."""
    return (cfg.num_envs + cfg.heldout_envs) * max(cfg.rollout_steps, env.config.max_steps)


def work_bytes(env: PursuitEnv, cfg: BCTDConfig, env_bytes: float, network: str | None) -> float:
    """Bytes the pretraining program holds for one seed, in units of one env's state
    (`env_bytes`): a per env step of the demonstrations (their rollout and what the sweeps
    build from it) and b per sample of a minibatch (its activations), with a and b of the
    learner's `network` fitted to the compiled program's memory analysis
    (docs/performance.md "Memory")."""
    a, b = (9.2, 50.0) if network == "entity" else (3.8, 0.6)
    minibatch = cfg.num_envs * cfg.rollout_steps / cfg.minibatches
    return (a * demo_env_steps(env, cfg) + b * minibatch) * env_bytes


def heldout_accuracy(actor: Actor, params, actor_in: jax.Array, expert_action: jax.Array,
                     mask: jax.Array | None = None) -> jax.Array:
    """How often the greedy actor, on `actor_in` (`actor.input` of the observations), picks
    the expert's action (over the agent-steps in mask; None: all)."""
    return losses.masked_mean(jnp.argmax(actor.apply(params, actor_in, built=True), -1) == expert_action, mask)


def pretrain(env: PursuitEnv, cfg: BCTDConfig, actor: Actor, critic: Critic, actor_params, critic_params,
             key: jax.Array, td: bool = True, teacher: Teacher | None = None) -> BCTDResult:
    """Collect the teacher's (None: the paper's APF) demonstrations and run BC (+ TD when
    td) for cfg.sweeps sweeps; jit-able. The teacher acts with cfg.teacher_epsilon."""
    k_data, k_train = jax.random.split(key)
    teacher = with_epsilon(apf_teacher(env) if teacher is None else teacher, cfg.teacher_epsilon, env.n_actions)
    data, held = split_heldout(env, cfg, k_data, teacher)
    opt = optim.adam(cfg.lr, cfg.max_grad_norm, decay_steps=cfg.sweeps * cfg.minibatches)
    n = cfg.num_envs * cfg.rollout_steps
    mb = n // cfg.minibatches
    tr = data.tr

    # The actor's inputs are built once, not in every minibatch of every sweep.
    actor_in, held_in = actor.input(tr.obs), actor.input(held.tr.obs)
    # Pursuers sitting an episode out (all-zero observations) are no expert data.
    mask, held_mask = ObsLayout.playing(tr.obs), ObsLayout.playing(held.tr.obs)
    if cfg.filter_success:
        mask &= successful_episodes(tr)[..., None]

    def loss_fn(params, actor_in, expert_action, gstate, target, mask):
        ap, cp = params
        bc, acc = losses.bc_loss(actor.apply(ap, actor_in, built=True), expert_action, cfg.label_smoothing, mask)
        vl = losses.value_loss(critic.apply(cp, gstate), None, target, None) if td else jnp.zeros(())
        return cfg.bc_weight * bc + vl, (bc, acc, vl)

    grad_fn = jax.grad(loss_fn, has_aux=True)

    def sweep(carry, k):
        state, vn = carry
        if td:  # TD(lambda) targets from the critic's own values, denormalised
            v = vn.denormalize(critic.apply(state.params[1], tr.global_state))
            last_v = vn.denormalize(critic.apply(state.params[1], data.last_global_state))
            _, target = losses.compute_gae(tr.reward, v, tr.done, last_v, cfg.gamma, cfg.gae_lambda)
            vn = vn.update(target)
            target = vn.normalize(target)
        else:
            target = jnp.zeros_like(tr.reward)
        flat = jax.tree.map(lambda x: x.reshape((n,) + x.shape[2:]),
                            (actor_in, tr.action, tr.global_state, target, mask))

        def step(state, idx):
            grads, aux = grad_fn(state.params, *jax.tree.map(lambda x: x[idx], flat))
            return state.apply_gradients(grads=grads), aux

        perm = jax.random.permutation(k, n).reshape(cfg.minibatches, mb)
        state, (bc, acc, vl) = jax.lax.scan(step, state, perm)
        out = {"bc_loss": bc.mean(), "bc_accuracy": acc.mean(), "value_loss": vl.mean(),
               "heldout_accuracy": heldout_accuracy(actor, state.params[0], held_in, held.tr.action, held_mask)}
        return (state, vn), out

    init = (optim.train_state((actor_params, critic_params), opt), losses.ValueNorm.create())
    (state, vn), history = jax.lax.scan(sweep, init, jax.random.split(k_train, cfg.sweeps))
    (ap, cp) = state.params
    return BCTDResult(ap, cp, vn, history, tr.done.sum(), tr.success.sum(), jnp.float32(demo_env_steps(env, cfg)))
