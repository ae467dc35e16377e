"""Hardware-order joint arrays <-> motor arrays: the same except in the four ankle slots, where
joint space is (pitch, roll) and motor space is (upper, lower) crank angles (motor 4/10 in the
pitch slot, 5/11 in the roll slot), mapped through the closed chain of :mod:`ankle`.

The driver maps states motor -> joint and commands joint -> motor; an emulator face with a
serial-ankle model maps the other way round. Gains are not mapped: the ankle motors get the
joint kp/kd of their slot, as Fourier's software does (a motor-diagonal PD law cannot reproduce
an arbitrary joint-diagonal one: its roll/pitch stiffness ratio is fixed by the linkage).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pimd.drivers.gr1.ankle import AnkleGeometry, AnklePair, ankle_rates, ankle_torque, motor_rates, motor_torque
from pimd.errors import ConfigError

ANKLE_SLOTS = (("l_ankle_pitch", "l_ankle_roll"), ("r_ankle_pitch", "r_ankle_roll"))  # rows left, right


class Mapped(NamedTuple):
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    clamped: np.ndarray  # (2,) bool: left, right ankle outside the workspace (moved into it)
    excess: np.ndarray  # (2,) rad: how far the given motor angles (or pose) were from the reported one


class MappedCommand(NamedTuple):
    q: np.ndarray
    dq: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau: np.ndarray
    clamped: np.ndarray


class MotorSpace:
    def __init__(self, joint_names: tuple[str, ...], geometry: AnkleGeometry):
        try:
            self.slots = np.array([[joint_names.index(p), joint_names.index(r)] for p, r in ANKLE_SLOTS])
        except ValueError:
            raise ConfigError(f"GR-1 motor space: hardware joints must include {ANKLE_SLOTS}") from None
        self.n = len(joint_names)
        self.pair = AnklePair(geometry)

    # -- driver: state in, command out ---------------------------------------------------------
    def state_from_motors(self, q_m: np.ndarray, dq_m: np.ndarray, tau_m: np.ndarray) -> Mapped:
        s = self.slots
        sol = self.pair.forward(q_m[s])
        j = self.pair.jacobian(sol.pose)  # at the pose itself, not the solve's last iterate
        q, dq, tau = q_m.copy(), dq_m.copy(), tau_m.copy()
        q[s] = sol.pose
        dq[s] = ankle_rates(j, dq_m[s])
        tau[s] = ankle_torque(j, tau_m[s])
        return Mapped(q, dq, tau, sol.clamped, np.abs(sol.motors - q_m[s]).max(axis=1))

    def _joints_to_motors(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray):
        """Positions, rates and torques from ankle joints to motors (inverse solve), and the solve."""
        s = self.slots
        sol = self.pair.inverse(q[s])
        q_m, dq_m, tau_m = q.copy(), dq.copy(), tau.copy()
        q_m[s] = sol.motors
        dq_m[s] = motor_rates(sol.jacobian, dq[s])
        tau_m[s] = motor_torque(sol.jacobian, tau[s])
        return q_m, dq_m, tau_m, sol

    def command_to_motors(self, q: np.ndarray, dq: np.ndarray, kp: np.ndarray, kd: np.ndarray,
                          tau: np.ndarray) -> MappedCommand:
        q_m, dq_m, tau_m, sol = self._joints_to_motors(q, dq, tau)
        return MappedCommand(q_m, dq_m, kp, kd, tau_m, sol.clamped)

    # -- emulator face over a serial-ankle model: the robot's side ------------------------------
    def state_to_motors(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> Mapped:
        q_m, dq_m, tau_m, sol = self._joints_to_motors(q, dq, tau)
        return Mapped(q_m, dq_m, tau_m, sol.clamped, np.abs(sol.pose - q[self.slots]).max(axis=1))

    def command_from_motors(self, q_m: np.ndarray, dq_m: np.ndarray, kp_m: np.ndarray, kd_m: np.ndarray,
                            tau_m: np.ndarray) -> MappedCommand:
        """The motors' PD laws seen from the ankle joints: targets by forward solve, gains as the
        diagonal of J^T diag(k) J (the pitch-roll coupling it leaves out is what a serial-ankle
        model cannot represent), feed-forward through J^T."""
        s = self.slots
        sol = self.pair.forward(q_m[s])
        j = self.pair.jacobian(sol.pose)  # (2 sides, 2 motors, 2 joints)
        q, dq, kp, kd, tau = q_m.copy(), dq_m.copy(), kp_m.copy(), kd_m.copy(), tau_m.copy()
        q[s] = sol.pose
        dq[s] = ankle_rates(j, dq_m[s])
        kp[s] = np.einsum("smj,sm->sj", j * j, kp_m[s])
        kd[s] = np.einsum("smj,sm->sj", j * j, kd_m[s])
        tau[s] = ankle_torque(j, tau_m[s])
        return MappedCommand(q, dq, kp, kd, tau, sol.clamped)
