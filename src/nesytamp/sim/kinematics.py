"""Forward and differential inverse kinematics of the arm for the controller.

A kinematics-only MuJoCo model of the UR10e alone (same base pose as the cell) is used, so
computing a Jacobian at a reference configuration never touches the simulation's data.

The controlled TCP is the *nominal* socket tip: the flange pose plus the nominal tool offset
along the flange z axis (``Scene.nominal_tcp_offset``). It is what the robot believes; tool
wear moves the true socket (site ``socket_tip``) and the kinematics do not know it.

Tool-down convention: a TCP pose (x, y, z, yaw) means the flange z axis points along world -z
and the flange x axis is world x turned by yaw about z, i.e. R_flange = Rz(yaw) · diag(1,-1,-1).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from nesytamp.sim import kernels
from nesytamp.sim.ur10e import MAX_JOINT_SPEED, add_ur10e

TOOL_DOWN = np.diag([1.0, -1.0, -1.0])


def wrap_angle(a: float) -> float:
    """Map an angle to (-π, π]."""
    return -((-a + math.pi) % (2.0 * math.pi) - math.pi)


def tool_down_rotation(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ TOOL_DOWN


def rotation_error(r_des: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame, rad) that turns ``r`` into ``r_des``."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, (r_des @ r.T).ravel())
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


class ArmKinematics:
    """FK/Jacobian of the nominal TCP, on a private arm-only model."""

    def __init__(
        self, base_pos: tuple[float, float, float], base_yaw: float, tcp_offset: float
    ) -> None:
        spec = mujoco.MjSpec()
        spec.compiler.degree = False
        add_ur10e(spec, base_pos, base_yaw)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.tcp_offset = float(tcp_offset)
        self._site = self.model.site("flange").id
        self._body = int(self.model.site_bodyid[self._site])
        self.max_speed = np.array(MAX_JOINT_SPEED)
        self.lower = self.model.jnt_range[:, 0].copy()
        self.upper = self.model.jnt_range[:, 1].copy()
        # Views for the controller's per-tick calls (``tcp_pose``, ``jacobian_view``).
        self._qpos = self.data.qpos[:6]
        self._xpos = self.data.site_xpos[self._site]
        self._xmat = self.data.site_xmat[self._site]
        self._rot = self._xmat.reshape(3, 3)
        self._jac = np.zeros((6, self.model.nv))
        # The compiled per-tick path (``sim.kernels``): the model's and data's addresses (valid
        # while ``self`` holds them), the target and error of a pose-error call, its scratch.
        self._addresses = (self.model._address, self.data._address)
        self._target = np.zeros(4)
        self._error = np.zeros(6)
        self._work = np.zeros(kernels.WORK)

    def _update(self, q: np.ndarray) -> None:
        self._qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nominal TCP position (world, m) and flange rotation matrix at joint angles ``q``."""
        self._update(q)
        r = self.data.site_xmat[self._site].reshape(3, 3).copy()
        p = self.data.site_xpos[self._site] + self.tcp_offset * r[:, 2]
        return p, r

    def tcp_pose(self, q: np.ndarray) -> tuple[float, float, float, float]:
        """(x, y, z, yaw) of the nominal TCP; yaw is the flange x axis' heading (rad). The
        same sums as ``fk``, element by element (``kernels.tcp_pose``)."""
        model, data = self._addresses
        return kernels.tcp_pose(model, data, self._qpos, q, self._xpos, self._xmat, self.tcp_offset)

    def tilt(self, q: np.ndarray) -> float:
        """Angle (rad) between the tool axis and the world's -z."""
        _, r = self.fk(q)
        return math.acos(max(-1.0, min(1.0, -r[2, 2])))

    def jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(J 6x6, TCP position, flange rotation) at ``q``: J maps joint rates to the TCP's
        linear and the flange's angular velocity (world frame)."""
        jac, p, r = self.jacobian_view(q)
        return jac.copy(), p, r.copy()

    def jacobian_view(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``jacobian(q)`` with J and the rotation as views of the kinematics' own buffers,
        overwritten by the next call (for the controller, which uses them at once)."""
        p = np.empty(3)
        model, data = self._addresses
        kernels.tcp_jacobian(
            model,
            data,
            self._qpos,
            q,
            self._xpos,
            self._xmat,
            self.tcp_offset,
            self._body,
            self._jac,
            p,
        )
        return self._jac[:, :6], p, self._rot

    def pose_error_view(
        self, q: np.ndarray, x: float, y: float, z: float, yaw: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(J, e) at ``q``: ``jacobian_view``'s J and the error of the nominal TCP towards the
        tool-down pose (x, y, z, yaw), e = [target - position (m); ``rotation_error`` of the
        flange (rad)] (6,), both views overwritten by the next call."""
        t = self._target
        t[0], t[1], t[2], t[3] = x, y, z, yaw
        model, data = self._addresses
        kernels.ik_pose_error(
            model,
            data,
            self._qpos,
            q,
            self._xpos,
            self._xmat,
            self.tcp_offset,
            self._body,
            t,
            self._work,
            self._jac,
            np.empty(3),
            self._error,
        )
        return self._jac[:, :6], self._error

    def ik_step(
        self, q: np.ndarray, p_des: np.ndarray, yaw_des: float, damping: float = 1e-3
    ) -> tuple[np.ndarray, float, float]:
        """One damped-least-squares step towards the tool-down pose (p_des, yaw_des).

        Returns (q_new, position error before the step (m), orientation error (rad))."""
        jac, p, r = self.jacobian(q)
        e = np.concatenate([p_des - p, rotation_error(tool_down_rotation(yaw_des), r)])
        jjt = jac @ jac.T + (damping**2) * np.eye(6)
        dq = jac.T @ np.linalg.solve(jjt, e)
        return q + dq, float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))

    def solve(
        self,
        p_des: np.ndarray,
        yaw_des: float,
        q_seed: np.ndarray,
        tol: float = 1e-7,
        max_iter: int = 200,
    ) -> np.ndarray | None:
        """Full IK from ``q_seed`` (None if it does not converge within the joint limits)."""
        q = np.array(q_seed, dtype=float)
        for _ in range(max_iter):
            q_new, ep, er = self.ik_step(q, p_des, yaw_des, damping=1e-2)
            step = q_new - q
            scale = min(1.0, 0.3 / max(1e-12, float(np.abs(step).max())))
            q = q + scale * step
            if ep < tol and er < tol:
                break
        else:
            return None
        if np.any(q < self.lower) or np.any(q > self.upper):
            return None
        return q
