"""The simulated iiwa on MuJoCo MJX tracking the setpoint trajectory.

Each decision step (``dt`` s) covers ``substeps = dt / physics_dt`` physics
steps (checked to be a whole number; ``physics_dt <= 1/240`` s). At the end of
physics substep ``k`` (time ``tau_k = k * physics_dt`` into the interval) the
reference is the setpoint trajectory interpolated exactly at ``tau_k``
(:func:`jaxsafe.interpolate`: linear acceleration, quadratic velocity, cubic
position). The joint servos of ``assets/iiwa7.xml`` get the target
``q_ref + (kv / kp) v_ref``, so each applies ``kp (q_ref - q) + kv (v_ref - qd)``
within its torque limit, and gravity and Coriolis forces are compensated
through ``qfrc_applied = qfrc_bias`` (of the arm's dofs; one physics step old).

The tracking error of an interval is the largest ``|q - q_ref|`` (rad) over
its substeps and the arm's joints, measured at the substep ends.
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

import jaxsafe as js
from envs.config import whole_ratio
from envs.setpoints import SetpointState

__all__ = ["ASSETS", "IIWA7_XML", "MAX_PHYSICS_DT", "ArmSimulator", "load_model"]

ASSETS = pathlib.Path(__file__).resolve().parent / "assets"
IIWA7_XML = ASSETS / "iiwa7.xml"
N_ARM = 7
# The bound on the physics step (s); 1/240 s is PyBullet's default, the
# paper's simulator. Compared with a relative slack for 1/240 written in decimal.
MAX_PHYSICS_DT = 1.0 / 240.0
_DT_RTOL = 1e-9


def load_model(xml: str | None = None, physics_dt: float = MAX_PHYSICS_DT) -> mujoco.MjModel:
    """The MuJoCo model (``xml`` text, default ``assets/iiwa7.xml``) with ``timestep = physics_dt``.

    The arm's 7 hinge joints must come first in ``qpos``/``qvel`` and its 7
    servos first among the actuators.
    """
    model = (mujoco.MjModel.from_xml_path(str(IIWA7_XML)) if xml is None
             else mujoco.MjModel.from_xml_string(xml))
    model.opt.timestep = physics_dt
    if model.nu < N_ARM or model.nv < N_ARM:
        raise ValueError("xml: the model must start with the iiwa's 7 joints and servos")
    return model


class ArmSimulator:
    """MJX simulation of the arm (and what is attached to it) following setpoints.

    ``ArmSimulator(dt, physics_dt, xml=None)``: ``dt`` the decision step (s),
    ``physics_dt`` the physics step (s). Raises ``ValueError`` naming
    ``physics_dt`` when it is larger than 1/240 s or does not divide ``dt``.
    """

    def __init__(self, dt: float, physics_dt: float, xml: str | None = None):
        if physics_dt > MAX_PHYSICS_DT * (1.0 + _DT_RTOL):
            raise ValueError(f"physics_dt must be <= 1/240 s, got {physics_dt!r}")
        self.substeps = whole_ratio(dt, physics_dt, "physics_dt")
        self.dt = float(dt)
        self.physics_dt = float(physics_dt)
        self.model = load_model(xml, physics_dt)
        self.mjx_model = mjx.put_model(self.model)
        gain = np.asarray(self.model.actuator_gainprm[:N_ARM, 0], np.float32)
        bias_v = np.asarray(-self.model.actuator_biasprm[:N_ARM, 2], np.float32)
        self._kv_over_kp = jnp.asarray(bias_v / gain)
        self._qpos0 = jnp.asarray(self.model.qpos0, jnp.float32)

    @property
    def physics_steps_per_decision(self) -> int:
        return self.substeps

    def init(self, arm_qpos, qpos_rest=None) -> mjx.Data:
        """MJX data at rest with the arm at ``arm_qpos`` ``(7,)`` and the servos holding it.

        ``qpos_rest``: the other coordinates (after the arm's), default the model's ``qpos0``.
        """
        qpos = self._qpos0.at[:N_ARM].set(jnp.asarray(arm_qpos, jnp.float32))
        if qpos_rest is not None:
            qpos = qpos.at[N_ARM:].set(jnp.asarray(qpos_rest, jnp.float32))
        data = mjx.make_data(self.mjx_model)
        data = data.replace(qpos=qpos, ctrl=data.ctrl.at[:N_ARM].set(qpos[:N_ARM]))
        return self.forward(data)

    def forward(self, data: mjx.Data) -> mjx.Data:
        """``mjx.forward`` (after editing ``qpos``/``qvel``), with the compensation refreshed."""
        return self._compensate(mjx.forward(self.mjx_model, data))

    def _compensate(self, data: mjx.Data) -> mjx.Data:
        applied = data.qfrc_applied.at[:N_ARM].set(data.qfrc_bias[:N_ARM])
        return data.replace(qfrc_applied=applied)

    def track(self, data: mjx.Data, setpoint: SetpointState, acc_next):
        """Simulate one decision interval following the setpoints.

        ``setpoint``: the state at the start of the interval, ``acc_next`` the
        setpoint at its end. Returns ``(data, tracking_error)``, the error a
        float32 scalar in rad.
        """
        h = jnp.float32(self.physics_dt)
        dt = jnp.float32(self.dt)

        def substep(carry, k):
            d, err = carry
            tau = (k + 1).astype(jnp.float32) * h
            q_ref, v_ref, _ = js.interpolate(setpoint.pos, setpoint.vel, setpoint.acc,
                                             acc_next, dt, tau)
            d = d.replace(ctrl=d.ctrl.at[:N_ARM].set(q_ref + self._kv_over_kp * v_ref))
            d = self._compensate(mjx.step(self.mjx_model, d))
            err = jnp.maximum(err, jnp.abs(d.qpos[:N_ARM] - q_ref).max())
            return (d, err), None

        (data, err), _ = jax.lax.scan(substep, (data, jnp.float32(0.0)),
                                      jnp.arange(self.substeps))
        return data, err
