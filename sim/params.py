"""``BehaviourParams``: the constants of the built-in policies (:mod:`sim.behaviours`)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BehaviourParams:
    """Constants of the walker and the modes (metres, seconds, m/s)."""

    agent_strength: float = 1.0
    """Peak social repulsion between agents (velocity units at contact)."""
    agent_range: float = 0.35
    """Decay length of the agent repulsion."""
    anisotropy: float = 0.35
    """Weight of agents behind (1 = isotropic)."""
    agent_cutoff: float = 3.0
    """Neighbours farther than this (centre distance) are ignored."""
    pass_right: float = 0.4
    """Sideways share of the repulsion from agents ahead (breaks head-on deadlocks)."""
    wall_strength: float = 1.2
    wall_range: float = 0.18
    arrive: float = 0.6
    """Distance over which an agent slows down at its goal."""
    waypoint_reach: float = 0.8
    """A via point counts as passed within this distance, once the agent is past it."""
    avoid_lookahead: float = 7.0
    """How far ahead along its heading the robot's expected path is considered."""
    reaction_time: float = 1.0
    """Avoid and yield react to the robot only after this long into the episode (a pedestrian
    first walks as it was walking; the motion before the reaction is its reference)."""
    avoid_trigger: float = 4.5
    """Robot distance at which an avoiding pedestrian starts to step aside."""
    avoid_corridor: float = 1.75
    """Half-width of the robot's expected path that triggers avoid."""
    avoid_clearance: float = 2.2
    """Lateral distance from the robot's heading line that an avoiding pedestrian moves to."""
    avoid_behind: float = 2.0
    """Gap behind the robot that a crossing, avoiding pedestrian aims for."""
    avoid_pass_behind: bool = True
    """Whether an avoider whose route crosses the robot's path passes behind the robot."""
    avoid_cross_cos: float = 0.5
    """Its goal direction must point across the path by more than this (cosine to the normal)."""
    avoid_cross_lateral: float = 0.6
    """Share of its speed a crossing avoider at least puts into stepping off the path."""
    avoid_min_step: float = 1.3
    """Smallest sideways step (m) of an avoiding pedestrian, from where it noticed the robot."""
    avoid_gain: float = 1.5
    avoid_max_lateral: float = 1.0
    robot_repulsion_avoid: float = 2.0
    """Factor on the robot's repulsion for avoiding pedestrians."""
    yield_trigger: float = 4.0
    """Robot distance at which a yielding pedestrian slows down."""
    yield_speed: float = 0.06
    """Fraction of its preferred speed a yielding pedestrian keeps."""
    yield_release: float = 0.8
    """The robot counts as passed once this far behind the pedestrian along the robot's heading."""
    yield_timeout: float = 5.0
    follow_gap: float = 1.3
    """Free gap kept behind the robot (surface to surface)."""
    follow_gain: float = 0.9
    follow_engage: float = 6.0
    overtake_lane: float = 0.75
    """Free lateral gap beside the robot on the passing lane."""
    overtake_ahead: float = 2.0
    """How far ahead (beyond both radii) before cutting back."""
    overtake_done: float = 3.0
    overtake_margin: float = 0.8
    """An overtaker walks at least this much faster than the robot while passing."""
    overtake_lateral_gain: float = 1.2
    overtake_max_lateral: float = 0.8
    robot_heading_tau: float = 0.8
    """Time constant (s) of the robot heading as pedestrians perceive it."""
    robot_strength: float = 0.8
    robot_horizon: float = 1.0
    """Look-ahead (s) of the robot's avoidance (constant-velocity prediction)."""
    robot_max_turn: float = 0.9
    """Largest angle (rad) between the robot's command and its goal bearing."""
    robot_range: float = 0.4
    hesitation_time: float = 0.6
    jerk_memory: float = 0.7
    min_expressed: float = 1.5
    """Seconds a mode's controller must act before the mode counts as expressed (``engaged``)."""
    ped_noise: float = 0.04
    """Standard deviation (m/s) of the pedestrians' correlated velocity noise."""
    link_gain: float = 1.2
    """Gain (1/s) pulling a linked pedestrian to its place beside or behind its leader."""
    link_gap: float = 0.8
    """Free gap (m, surface to surface) a ``behind`` link keeps behind its leader."""
    link_max_offset: float = 1.2
    """Longest offset (m) a ``beside`` link keeps from its leader (its start offset, shortened)."""
    pause_clear: float = 7.0
    """A pause (a stop not caused by the robot) starts only with the robot at least this far (m)."""
