"""Environments for learning safe KUKA iiwa motions (brax ``Env`` interface).

``envs.make(name, **config)`` builds one; ``envs.registered()`` lists the names.
Every environment's ``State.metrics`` holds float32 scalars per environment,
at least ``velocity``, ``violation``, ``max_pos`` and ``max_vel`` (see
:class:`envs.setpoints.IntervalReport`), and ``State.info`` the step count
(``"step"``) and the setpoint state (``"setpoint"``).
"""

from envs.registry import default_config, make, registered

__all__ = ["make", "registered", "default_config"]
