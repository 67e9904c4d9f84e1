"""The task's numbers: a frozen, hashable config validated at construction.

Geometry (arena, radii, counts, dt) comes from the scene XML; everything here is what an
MJCF file cannot say. The defaults marked "calibrated" were fixed once by
`scripts/calibrate.py` (docs/task.md has the table) and are frozen: learning
targets are met by better learning, never by retuning these.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

from mjx_pursuit import checks

TASK_VERSION = 2
"""The task's version, written into every run's config.json. 1: obstacles that bodies
passed through and capture when all pursuers were near. 2: obstacles, walls and bodies
block through MuJoCo contacts, and capture means surround. A checkpoint of another
version trained on another task and is refused."""


PHYSICS_VARIANTS: dict[str, dict[str, float | int | str]] = {
    "scene": {},
    "ls1": {"ls_iterations": 1},
    "contacts12": {"max_contacts": 12},
    "contacts12_ls1": {"max_contacts": 12, "ls_iterations": 1},
    "contacts8": {"max_contacts": 8},
    "substeps4": {"substeps": 4, "margin": 0.0075, "ls_iterations": 1},
    "substeps3": {"substeps": 3, "margin": 0.01, "ls_iterations": 1},
}
"""Solver and contact settings that stand in for the scene's own (`EnvConfig.physics_variant`):
`iterations`, `ls_iterations`, `solver` ('newton' or 'cg'): MuJoCo's `<option>`; `substeps`:
physics steps per control step (the timestep becomes control_dt / substeps); `margin`: the
contact margin of every colliding geom; `max_contacts`: how many contacts MJX keeps per
physics step, those of least distance (MuJoCo's `max_contact_points`), so the solver has
that many rows instead of one per candidate pair: the same physics while no more are
active at once (docs/performance.md measures how many are). Each passes the accuracy checks of
tests/test_physics.py (C MuJoCo's steps, the penetration bound); their cost and accuracy are
in docs/performance.md."""


CALIBRATED_VARIANTS = ("scene", "ls1", "contacts12", "contacts12_ls1")
"""The PHYSICS_VARIANTS that leave the calibration figures where they are (random, chase and
APF on 1000 episodes at the calibration seed inside the scene's 95 % intervals;
`scripts/contact_budget.py`, docs/performance.md): the task's own physics, computed another way."""


@dataclasses.dataclass(frozen=True)
class EnvConfig(checks.Config):
    # --- scene ---
    scene: str | None = None
    """MJCF path; None is the packaged default scene (`models/pursuit.xml` in a checkout)."""
    max_steps: int = 50
    """Episode limit T_max in control steps."""
    control_dt: float = 0.1
    """The control period in seconds: one env step. MuJoCo's timestep (the scene's
    `option timestep`) must divide it; the env takes control_dt / timestep physics
    substeps per control step."""
    physics: Literal["mjx", "pass_through"] = "mjx"
    """'mjx': MJX steps the scene with its contacts and constraint solver, so obstacles,
    walls and bodies block. 'pass_through': the same point-mass kinematics in plain JAX
    with no contacts (bodies pass through obstacles and each other, walls clamp), kept
    only as a reference for benchmarks and comparisons; it is not the task."""

    physics_variant: str = "scene"
    """A name of PHYSICS_VARIANTS: 'scene' steps with the scene's own solver options,
    timestep and contact margins; another name overrides them in the model MJX steps."""
    mjx_substep: Literal["auto", "step", "rounds", "fused"] = "auto"
    """How MJX advances a physics substep. 'step': `mjx.step`. 'auto': where the scene has
    slide joints only and nothing else makes forces depend on the state
    (`physics.constant_stages_blocker`), the stages whose results are the same in every
    state are computed once and each substep runs the rest, Newton's step in MJX's own loop
    with its Hessian built by multiply and sum and factorised in plain JAX
    (`physics.cholesky_solve`), not by a matrix product and a LAPACK or cuSOLVER call per
    env; otherwise `mjx.step`. 'rounds': as 'auto', with no loop over substeps or solver
    iterations: the substeps written out and the solver's iterations run as fixed rounds
    (`physics.solve_in_rounds`), Newton's step as MJX takes it. 'fused': as 'rounds', Newton's
    step as 'auto' takes it. Beyond `Physics.loop_gradient_max_dofs` dofs (a swarm) 'auto'
    and 'fused' factorise as MJX does. Off the CPU, in a scene of at most that many dofs,
    'auto' solves as 'fused' with the line search's loop written out too, its substeps kept
    in a scan (`Physics.fused_off_cpu`). All give the same steps."""
    mjx_impl: Literal["jax", "warp"] = "jax"
    """Which implementation of MJX steps the scene. 'jax': MJX in JAX, on any device, with
    the substeps `mjx_substep` names. 'warp': MuJoCo Warp, which mujoco-mjx brings, through
    `mjx.step` per substep (mjx_substep 'auto' or 'step'), on a CUDA GPU or, slowly, the CPU;
    needs warp-lang (the `warp` extra) and a scene without a contact budget. The env's
    collision checks use MJX's JAX collision either way."""
    warp_envs: int = 4096
    """Under mjx_impl 'warp', the most envs stepped at once (under `vmap`, all levels
    together): MuJoCo Warp holds one pool of contacts for all of them, sized for this many
    envs; a step mapped over more is refused when it is traced."""

    # --- a scene family (docs/task.md): each episode plays part of the scene ---
    pursuer_counts: tuple[int, int] | None = None
    """(lo, hi): each episode plays the first n of the scene's pursuers, n drawn uniformly
    from lo..hi (hi at most the scene's N); the others sit out. None plays all."""
    obstacle_counts: tuple[int, int] | None = None
    """(lo, hi) of the scene's obstacles, likewise (0 <= lo); None places all."""
    evader_counts: tuple[int, int] | None = None
    """(lo, hi) of the scene's evaders, likewise (1 <= lo); None plays all."""

    # --- bodies (docs/task.md) ---
    pursuer_max_speed: float = 1.0
    evader_max_speed: float = 0.8
    pursuer_max_accel: float = 2.0
    evader_max_accel: float = 6.0
    """Calibrated: an agile evader (it turns within a few substeps) slips out of a blind
    chase; its speed stays capped at evader_max_speed."""

    # --- task ---
    capture_radius: float = 0.3
    """d_c, centre to centre: every pursuer within it, and the evader surrounded. Calibrated."""
    capture_pursuers: int | None = None
    """How many pursuers within d_c must surround an evader to capture it; None is
    ceil(N / K): all N with one evader."""
    safety_radius: float = 0.06
    """d_s: pursuers collide closer than 2 d_s (centre to centre); a pursuer collides with
    an obstacle or a wall when its centre is closer than d_s to the surface, or when they
    touch (MuJoCo's contact is active: within the contact margin)."""
    collision_terminal: bool = False
    """End the episode on any collision (the paper only penalises them)."""
    sensing_range: float = 1.0
    """Obstacles whose surface is farther than this from a pursuer are zero-padded."""
    observed_obstacles: int | None = None
    """How many nearest obstacles a pursuer observes; None means all M."""
    observed_pursuers: int | None = None
    """How many nearest other pursuers a pursuer observes; None means all N - 1. For
    swarms: the observation grows with this, not with N."""
    observed_evaders: int | None = None
    """How many nearest uncaptured evaders a pursuer observes; None means all K."""

    # --- episode starts ---
    spawn_margin: float = 0.1
    """Spawn points keep this distance from the walls."""
    spawn_separation: float = 0.3
    """Minimum distance between any two spawn points (pursuers and evader)."""
    obstacle_clearance: float = 0.1
    """Minimum gap between an obstacle's surface and a spawn point or another obstacle."""
    placement_tries: int = 64
    """Candidate positions drawn per spawn point or obstacle."""

    # --- APF expert (the paper's k_att, k_rep, d0) ---
    k_att: float = 2.0
    k_rep: float = 1.5
    d0: float = 0.5
    k_damp: float = 1.0
    """Velocity damping in the expert: F -= k_damp v. Calibrated."""
    agent_repulsion_range: float = 0.15
    """Pursuers repel each other by the obstacle law within this centre distance (just
    past the collision distance 2 d_s; at 0.25 they could not all close in)."""
    apf_walls: bool = True
    """The walls repel the expert like obstacles (range d0); without it pursuers pinned
    between an obstacle and a wall stay there."""
    apf_static_force: float = 1e-3
    """Below this |F| the expert chooses the static action."""

    # --- evader ---
    flee_range: float = 0.3
    """Pursuers farther than this do not repel the evader. Calibrated."""
    flee_gain: float = 1.5
    """k of the evader's pursuer repulsion. Calibrated."""
    wander_turn: float = 0.5
    """Std (rad) of the wandering heading's change per step when no force acts."""
    wander_accel: float = 0.5
    """Wandering acceleration as a fraction of the evader's max."""

    # --- reward (paper §3.2 (5)) ---
    w_track: float = 10.0
    """Weight of the distance decrease d_{t-1} - d_t, per pursuer."""
    w_collide: float = 1.0
    """Penalty per colliding pursuer per step."""
    w_step: float = 0.1
    """Weight of the step penalty -t / T_max, per pursuer."""
    r_success: float = 10.0

    def as_family(self, ranges, folder) -> EnvConfig:
        """This config on a scene family of `ranges` ((lo, hi) pursuers, obstacles,
        evaders; `checks.parse_count_ranges`): on its own scene or, without one, on a
        builder scene of the family's largest counts written into `folder`."""
        from mjx_pursuit.scene.builder import write_scene

        (n, m, k) = ranges
        scene = self.scene
        if scene is None:
            scene = str(write_scene(Path(folder) / "family.xml", n[1], m[1], n_evaders=k[1]))
        return self.replace(scene=scene, pursuer_counts=tuple(n), obstacle_counts=tuple(m), evader_counts=tuple(k))

    def __post_init__(self):
        checks.require_int(self, ["max_steps", "placement_tries"])
        checks.require_positive(self, [
            "pursuer_max_speed", "evader_max_speed", "pursuer_max_accel", "evader_max_accel",
            "capture_radius", "safety_radius", "sensing_range", "spawn_separation", "control_dt", "d0",
            "agent_repulsion_range", "flee_range"])
        checks.require_non_negative(self, [
            "k_att", "k_rep", "k_damp", "flee_gain", "wander_turn", "spawn_margin", "obstacle_clearance",
            "w_track", "w_collide", "w_step", "r_success"])
        checks.require_in(self, "wander_accel", 0.0, 1.0)
        checks.require_one_of(self, "mjx_substep", ("auto", "step", "rounds", "fused"))
        checks.require_one_of(self, "physics", ("mjx", "pass_through"))
        checks.require_one_of(self, "physics_variant", tuple(PHYSICS_VARIANTS))
        checks.require_one_of(self, "mjx_impl", ("jax", "warp"))
        checks.require_int(self, ["warp_envs"])
        if self.mjx_impl == "warp" and self.mjx_substep not in ("auto", "step"):
            raise ValueError(f"EnvConfig.mjx_substep {self.mjx_substep!r} runs MJX's JAX solver in rounds; with "
                             "mjx_impl 'warp' use 'auto' or 'step'")
        if self.mjx_impl == "warp" and "max_contacts" in PHYSICS_VARIANTS[self.physics_variant]:
            raise ValueError(f"EnvConfig.physics_variant {self.physics_variant!r} keeps only the nearest contacts, "
                             "which MuJoCo Warp does not apply; with mjx_impl 'warp' use a variant without "
                             "max_contacts")
        for name in ("observed_obstacles", "observed_pursuers", "observed_evaders"):
            if getattr(self, name) is not None:
                checks.require_int(self, [name], low=0)
        if self.capture_pursuers is not None:
            checks.require_int(self, ["capture_pursuers"], low=1)
        for name, low in (("pursuer_counts", 1), ("obstacle_counts", 0), ("evader_counts", 1)):
            checks.require_count_range(self, name, low)
