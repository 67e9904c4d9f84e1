"""The task's numbers: a frozen, hashable config validated at construction.

Geometry (arena, radii, counts, dt) comes from the scene XML; everything here is what an
MJCF file cannot say. The defaults marked "calibrated" were fixed once by
`scripts/calibrate.py` (SPEC §1a; the README has the table) and are frozen: learning
targets are met by better learning, never by retuning these.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Literal

TASK_VERSION = 2
"""The task's version, written into every run's config.json. 1: obstacles that bodies
passed through and capture when all pursuers were near. 2: obstacles, walls and bodies
block through MuJoCo contacts, and capture means surround. A checkpoint of another
version trained on another task and is refused."""


def require_at_least_1(cfg, names) -> None:
    """Raise, naming the config class and field, if any of `names` is below 1. Shared by
    every frozen config dataclass of the package."""
    for name in names:
        value = getattr(cfg, name)
        if value < 1:
            raise ValueError(f"{type(cfg).__name__}.{name} must be at least 1, got {value}")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    # --- scene ---
    scene: str | None = None
    """MJCF path; None is the default scene `models/pursuit.xml`."""
    max_steps: int = 50
    """Episode limit T_max in control steps."""
    physics: Literal["mjx", "jax"] = "mjx"
    """'mjx' steps MuJoCo MJX; 'jax' is the same kinematics written in plain JAX
    (the closed-form reference that benchmarks compare against)."""
    mjx_integration: Literal["auto", "forward", "model"] = "auto"
    """How MJX advances a step. 'model': `mjx.step` with the scene's integrator (RK4).
    'forward': where the scene selects RK4 and its accelerations cannot depend on position
    or velocity (slide joints, fixed-gain actuators without bias or dynamics, no springs,
    damping, fluid or constraints; `pursuit.closed_form_blocker` checks), `mjx.forward`
    computes them and the step is integrated in closed form, which is what RK4 gives for a
    constant acceleration, at one forward pass instead of four. 'auto': the same, but what
    the forward pass's position and velocity stages compute (mass matrix and its
    factorisation, bias and passive forces, actuator moments), which in such a scene is
    the same in every state, is computed once; each step runs MJX's actuation and
    acceleration stages (`mjx.fwd_actuation`, `mjx.fwd_acceleration`). The three give the
    same steps; for any other scene 'auto' and 'forward' fall back to 'model'."""

    # --- bodies (SPEC §1) ---
    pursuer_max_speed: float = 1.0
    evader_max_speed: float = 0.8
    pursuer_max_accel: float = 2.0
    evader_max_accel: float = 1.2
    """Calibrated."""

    # --- task (SPEC §2) ---
    capture_radius: float = 0.35
    """d_c, centre to centre. Calibrated."""
    safety_radius: float = 0.06
    """d_s: pursuers collide closer than 2 d_s; a pursuer collides with an obstacle's
    surface or a wall closer than d_s."""
    collision_terminal: bool = False
    """End the episode on any collision (the paper only penalises them)."""
    sensing_range: float = 1.0
    """Obstacles whose surface is farther than this from a pursuer are zero-padded."""
    observed_obstacles: int | None = None
    """K, how many nearest obstacles a pursuer observes; None means all M."""

    # --- episode starts ---
    obstacle_min_radius: float = 0.05
    """Obstacle radii are drawn uniformly in [this, the XML cylinder's radius]."""
    spawn_margin: float = 0.1
    """Spawn points keep this distance from the walls."""
    spawn_separation: float = 0.3
    """Minimum distance between any two spawn points (pursuers and evader)."""
    obstacle_clearance: float = 0.1
    """Minimum gap between an obstacle's surface and a spawn point or another obstacle."""
    placement_tries: int = 64
    """Candidate positions drawn per spawn point or obstacle."""

    # --- APF expert (SPEC §3; the paper's k_att, k_rep, d0) ---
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
    between an obstacle and a wall stay there (measured: most collisions were walls)."""
    apf_static_force: float = 1e-3
    """Below this |F| the expert chooses the static action."""

    # --- evader (SPEC §2) ---
    flee_range: float = 0.3
    """Pursuers farther than this do not repel the evader. Calibrated."""
    flee_gain: float = 1.5
    """k of the evader's pursuer repulsion. Calibrated."""
    wander_turn: float = 0.5
    """Std (rad) of the wandering heading's change per step when no force acts."""
    wander_accel: float = 0.5
    """Wandering acceleration as a fraction of the evader's max."""

    # --- reward (SPEC §2; paper §3.2 (5)) ---
    w_track: float = 10.0
    """Weight of the distance decrease d_{t-1} - d_t, per pursuer."""
    w_collide: float = 1.0
    """Penalty per colliding pursuer per step."""
    w_step: float = 0.1
    """Weight of the step penalty -t / T_max, per pursuer."""
    r_success: float = 10.0

    def __post_init__(self):
        positive = [
            "max_steps", "pursuer_max_speed", "evader_max_speed", "pursuer_max_accel",
            "evader_max_accel", "capture_radius", "safety_radius", "sensing_range",
            "obstacle_min_radius", "spawn_separation", "placement_tries", "d0",
            "agent_repulsion_range", "flee_range",
        ]
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"EnvConfig.{name} must be positive, got {getattr(self, name)!r}")
        for name in ["k_att", "k_rep", "k_damp", "flee_gain", "wander_turn", "spawn_margin",
                     "obstacle_clearance", "w_track", "w_collide", "w_step", "r_success"]:
            if getattr(self, name) < 0:
                raise ValueError(f"EnvConfig.{name} must be non-negative, got {getattr(self, name)!r}")
        if not 0 <= self.wander_accel <= 1:
            raise ValueError(f"EnvConfig.wander_accel must be in [0, 1], got {self.wander_accel}")
        if self.physics not in ("mjx", "jax"):
            raise ValueError(f"EnvConfig.physics must be 'mjx' or 'jax', got {self.physics!r}")
        if self.mjx_integration not in ("auto", "forward", "model"):
            raise ValueError("EnvConfig.mjx_integration must be 'auto', 'forward' or 'model', "
                             f"got {self.mjx_integration!r}")
        if self.observed_obstacles is not None and self.observed_obstacles < 0:
            raise ValueError(f"EnvConfig.observed_obstacles must be >= 0 or None, got {self.observed_obstacles}")

    def replace(self, **changes) -> EnvConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> EnvConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown EnvConfig fields: {sorted(unknown)}")
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)
