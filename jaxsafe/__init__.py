"""jaxsafe: safe acceleration ranges for learning robot motions in JAX.

A policy outputs one scalar per joint in [-1, 1]; it is mapped linearly onto
the range of next acceleration setpoints that keeps position, velocity,
acceleration and jerk limits at every instant (Kiemel & Kroeger, ICRA 2021,
with continuous-time guarantees).
"""

from jaxsafe.chatter import chatter_acceleration_range, chatter_acceleration_range_with_status
from jaxsafe.kinematics import IntervalExtrema, interpolate, interval_extrema, step
from jaxsafe.limits import JointLimits
from jaxsafe.lookahead import lookahead_acceleration_range, lookahead_acceleration_range_with_status
from jaxsafe.ranges import (
    Solver,
    Status,
    acceleration_to_action,
    action_to_acceleration,
    safe_acceleration_range,
    safe_acceleration_range_with_status,
    safe_position_range,
    safe_velocity_range,
)
from jaxsafe.rollout import Trajectory, rollout
from jaxsafe.tight import tight_acceleration_range, tight_acceleration_range_with_status
from jaxsafe.violations import Violations, trajectory_violations

__all__ = [
    "JointLimits",
    "Solver",
    "Status",
    "safe_acceleration_range",
    "safe_acceleration_range_with_status",
    "lookahead_acceleration_range",
    "chatter_acceleration_range",
    "chatter_acceleration_range_with_status",
    "lookahead_acceleration_range_with_status",
    "tight_acceleration_range",
    "tight_acceleration_range_with_status",
    "safe_velocity_range",
    "safe_position_range",
    "action_to_acceleration",
    "acceleration_to_action",
    "step",
    "interpolate",
    "interval_extrema",
    "IntervalExtrema",
    "rollout",
    "Trajectory",
    "trajectory_violations",
    "Violations",
]

__version__ = "0.1.0"
