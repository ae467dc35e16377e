"""Operating modes and the joint command each produces, in hardware order.

passive (zero torque) -> stand-up (ramp measured -> default pose, gains ramped) -> hold
-> walk (policy); damp (kp 0, kd > 0) from any mode. Leaving damp needs an operator reset."""
from __future__ import annotations

import logging
from enum import Enum

import numpy as np

from pimd.contract import PolicyContract
from pimd.drivers.base import JointCommand
from pimd.observation import JointMap
from pimd.robot_config import RobotConfig

log = logging.getLogger("pimd.modes")


class Mode(str, Enum):
    PASSIVE = "passive"
    STANDUP = "standup"
    HOLD = "hold"
    WALK = "walk"
    DAMP = "damp"


# request -> (modes it is accepted in, mode it leads to)
TRANSITIONS = {
    "stand": ((Mode.PASSIVE,), Mode.STANDUP),
    "walk": ((Mode.HOLD,), Mode.WALK),
    "hold": ((Mode.WALK,), Mode.HOLD),
    "damp": (tuple(Mode), Mode.DAMP),
    "reset": ((Mode.DAMP,), Mode.PASSIVE),
}


class ModeMachine:
    def __init__(self, robot: RobotConfig, contract: PolicyContract, hardware: tuple[str, ...]):
        self.n = len(hardware)
        st = robot.stand
        self.default = np.array([robot.default_pose[j] for j in hardware])  # stand-up and hold
        # walk's pose: the policy's default for the joints it drives, its targets for the ones it holds
        pose = dict(robot.default_pose)
        pose.update(zip(contract.joint_names, contract.default_joint_pos))
        pose.update((h.name, h.target) for h in contract.held_joints)
        self.walk_pose = np.array([pose[j] for j in hardware])
        # a policy trained around another pose starts from its own: walk ramps there first (a position
        # hold keeps H1 on its default pose, not on unitree_rl_gym's straighter one, where it tips
        # backwards; from the deeper default, that policy falls at vx 0)
        self.walk_ramp_s = robot.stand.walk_ramp_s if not np.allclose(self.walk_pose, self.default, atol=1e-6) else 0.0
        self.stand_kp = np.array([st.kp[j] for j in hardware])
        self.stand_kd = np.array([st.kd[j] for j in hardware])
        self.standup_s = st.standup_s
        self.damp_kd = st.damping_kd
        self.policy_map = JointMap(hardware, contract.joint_names)
        # walk: policy joints get the contract's gains, the joints it holds (unitree_rl_gym's arms and
        # waist) its hold gains, the rest (head, wrists) stand gains
        self.walk_kp = self.stand_kp.copy()
        self.walk_kd = self.stand_kd.copy()
        self.policy_map.scatter(np.asarray(contract.kp), self.walk_kp)
        self.policy_map.scatter(np.asarray(contract.kd), self.walk_kd)
        if contract.held_joints:
            held = JointMap(hardware, tuple(h.name for h in contract.held_joints))
            held.scatter(np.array([h.kp for h in contract.held_joints]), self.walk_kp)
            held.scatter(np.array([h.kd for h in contract.held_joints]), self.walk_kd)
        for gains in (self.default, self.walk_pose, self.stand_kp, self.stand_kd, self.walk_kp, self.walk_kd):
            gains.flags.writeable = False  # shared by the commands that use them
        self.mode = Mode.PASSIVE
        self.time_in_mode = 0.0
        self.history: list[tuple[float, str, str]] = []  # (time, mode, why)
        self._start_q: np.ndarray | None = None  # the stand-up ramp's start: the pose measured in its first tick
        self._zero = np.zeros(self.n)
        self._zero.flags.writeable = False  # shared by every command's dq and tau_ff: nobody may write it

    def request(self, name: str, now: float, why: str = "operator") -> bool:
        allowed, target = TRANSITIONS[name]
        if self.mode not in allowed:
            # a warning like the loop's other refusals: the operator's console points at this log
            log.warning("request '%s' ignored in mode %s (accepted in: %s)", name, self.mode.value,
                        ", ".join(m.value for m in allowed))
            return False
        self.enter(target, now, why)
        return True

    def enter(self, mode: Mode, now: float, why: str) -> None:
        if mode == self.mode:
            return
        log.info("mode %s -> %s (%s)", self.mode.value, mode.value, why)
        self.mode = mode
        self.time_in_mode = 0.0
        self._start_q = None
        self.history.append((now, mode.value, why))

    @property
    def policy_active(self) -> bool:
        """In walk, once the ramp to the policy's pose is over: the policy steps."""
        return self.mode == Mode.WALK and self.time_in_mode >= self.walk_ramp_s

    def command(self, q_measured: np.ndarray, now: float, dt: float, policy_q: np.ndarray | None) -> JointCommand:
        """The tick's command. `policy_q`: policy joint targets (policy order), walk mode only."""
        self.time_in_mode += dt
        z = self._zero
        if self.mode == Mode.PASSIVE:
            return JointCommand(q=q_measured.copy(), dq=z, kp=z, kd=z, tau_ff=z)
        if self.mode == Mode.DAMP:
            return JointCommand.damping(self.n, self.damp_kd)
        if self.mode == Mode.STANDUP:
            if self._start_q is None:  # not the last passive tick's pose: a reset and a stand may come together
                self._start_q = q_measured.copy()
            q = self._ramp(self.default, min(1.0, self.time_in_mode / self.standup_s))
            g = min(1.0, 2.0 * self.time_in_mode / self.standup_s)  # gains reach full at half time
            if self.time_in_mode >= self.standup_s:
                self.enter(Mode.HOLD, now, "stand-up done")
            return JointCommand(q=q, dq=z, kp=g * self.stand_kp, kd=np.maximum(g, 0.2) * self.stand_kd, tau_ff=z)
        if self.mode == Mode.WALK and self.time_in_mode - dt < self.walk_ramp_s:  # this tick is in the ramp
            if self._start_q is None:
                self._start_q = q_measured.copy()
            q = self._ramp(self.walk_pose, min(1.0, self.time_in_mode / self.walk_ramp_s))
            return JointCommand(q=q, dq=z, kp=self.stand_kp, kd=self.stand_kd, tau_ff=z)
        if self.mode == Mode.WALK and policy_q is not None:
            q = self.walk_pose.copy()  # the joints the policy does not drive: held where they are
            self.policy_map.scatter(policy_q, q)
            return JointCommand(q, z, self.walk_kp, self.walk_kd, z)  # positional: the tick's command, ~0.4 us less
        pose = self.walk_pose if self.mode == Mode.WALK else self.default  # walk without a step: a stop
        return JointCommand(q=pose.copy(), dq=z, kp=self.stand_kp, kd=self.stand_kd, tau_ff=z)

    def _ramp(self, target: np.ndarray, s: float) -> np.ndarray:
        """From the pose measured when the ramp began to `target`, `s` of the way, smoothstepped
        (no velocity jump at either end)."""
        s = s * s * (3.0 - 2.0 * s)
        return self._start_q + s * (target - self._start_q)
