"""A teacher for distillation: an exported policy (ONNX, with its contract; recurrent or not) stepped
for every env of the batch in one ONNX Runtime call per step.

Each env has its own observation history, last action, recurrent state and gait clock (the time since
its episode started), all zeroed at its episode's start, as the daemon zeroes them at each start of
walk. The observation is built from the teacher's contract (its terms, scales, clip, joint order by
name, history) with the daemon's arithmetic (pimd.observation.BatchStep), from the env's noise-free
state: base angular velocity, projected gravity, command, q - default, dq, and the teacher's own
previous action. Its action becomes joint targets as the daemon's ActionMap makes them (per-joint
bounds, scale, default, soft limits); the joints it holds get their hold targets; the targets are
then written as the student's actions (through the student's default pose and scale)."""
from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np

from pimd.contract import PolicyContract
from pimd.errors import ContractError
from pimd.observation import BatchStep, push_history
from pimd.robot_config import RobotConfig
from pimd.runtime import OnnxPolicy, load_policy


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_teacher_policy(path: str | Path, robot: RobotConfig, where: str = "--teacher") -> OnnxPolicy:
    """The teacher's ONNX artifact, loaded and probed as the daemon loads a policy, and checked against
    the robot as the daemon checks it."""
    path = Path(path)
    if path.suffix != ".onnx":
        raise ContractError(f"{where} {path}: the trainer batches a teacher through ONNX Runtime: give the .onnx "
                            "pimd-export wrote beside it")
    try:
        policy = load_policy(path)
    except ContractError as e:
        raise ContractError(f"{where} {e}") from None
    policy.contract.check_against(robot, f"{where} {path}")
    return policy  # type: ignore[return-value]


def student_contract(base: PolicyContract, teacher: PolicyContract, where: str = "--teacher") -> PolicyContract:
    """The student's contract: the trainer's own (`base`), with the teacher's gains on every joint the
    teacher drives or holds (its targets mean what they mean only under the gains it was trained with)
    and, where the teacher has a gait clock, the clock term with the teacher's period: a student without
    it cannot tell the phase from its few steps of history."""
    if abs(teacher.dt - base.dt) > 1e-9:
        raise ContractError(f"{where}: the teacher's period is {teacher.dt:g} s, the trainer's {base.dt:g} s")
    gains = {j: (kp, kd) for j, kp, kd in zip(teacher.joint_names, teacher.kp, teacher.kd)}
    gains.update({h.name: (h.kp, h.kd) for h in teacher.held_joints})
    missing = [j for j in gains if j not in base.joint_names]
    if missing:
        raise ContractError(f"{where}: the teacher drives or holds joint '{missing[0]}', which the student "
                            f"({base.robot}'s policy.joints) does not drive")
    kp = tuple(gains.get(j, (p, d))[0] for j, p, d in zip(base.joint_names, base.kp, base.kd))
    kd = tuple(gains.get(j, (p, d))[1] for j, p, d in zip(base.joint_names, base.kp, base.kd))
    terms, period = base.obs_terms, None
    if teacher.gait_period is not None:
        clock = next(t for t in teacher.obs_terms if t.name == "gait_clock")
        terms, period = (*base.obs_terms, clock), teacher.gait_period
    c = dataclasses.replace(base, kp=kp, kd=kd, obs_terms=terms, gait_period=period)
    c.validate(where, "")
    return c


class BatchedTeacher:
    """`labels(env)`: the teacher's action for every env's current state, as the student's actions."""

    def __init__(self, policy: OnnxPolicy, student: PolicyContract, robot: RobotConfig, num_envs: int):
        c = self.contract = policy.contract
        self.path, self.session, self.N = policy.path, policy.session, num_envs
        names = student.joint_names
        self.idx = np.array([names.index(j) for j in c.joint_names], dtype=np.intp)  # student columns of its joints
        self.held_idx = np.array([names.index(h.name) for h in c.held_joints], dtype=np.intp)
        self.step = BatchStep(c)
        self.newest_first = c.history_order == "newest_first"
        self.low, self.high = c.action_bounds()
        self.default, self.scale = np.asarray(c.default_joint_pos), np.asarray(c.action_scale)
        m = robot.safety.soft_limit_margin
        self.lower = np.array([robot.limits[j].lower + m for j in c.joint_names])
        self.upper = np.array([robot.limits[j].upper - m for j in c.joint_names])
        s_default, s_scale = np.asarray(student.default_joint_pos), np.asarray(student.action_scale)
        self.s_default, self.s_scale = s_default, s_scale
        held = self.held_idx
        self.held_actions = (np.array([h.target for h in c.held_joints]) - s_default[held]) / s_scale[held]
        self.outputs = list(c.output_names)
        self.history = np.zeros((num_envs, c.history_length, c.one_step_dim), dtype=np.float32)
        self.last_action = np.zeros((num_envs, c.n_actions), dtype=np.float32)
        rec = c.recurrent
        self.state = {} if rec is None else {
            n: np.zeros((rec.layers, num_envs, rec.size), dtype=np.float32) for n in c.state_inputs}

    def observe(self, env) -> tuple[np.ndarray, np.ndarray | None]:
        """The teacher's inputs (obs_history, heights) for the env's current state; zeroes the memory of every
        env whose episode just started."""
        kin, fresh = env.kin, env.episode_len == 0
        if fresh.any():
            self.last_action[fresh] = 0.0
            for v in self.state.values():
                v[:, fresh] = 0.0
        i = self.idx
        step = self.step(env.commands, kin["ang_vel"], kin["gravity"], kin["q"][:, i], kin["dq"][:, i],
                         self.last_action, env.clock_time())
        push_history(self.history, step, self.newest_first, fresh)
        heights = None
        if self.contract.heights is not None:
            g = self.contract.heights
            z = env.world.terrain.heightmap.around(kin["pos"], kin["yaw"], g.points())
            r = z - kin["pos"][:, 2:3]
            heights = (np.clip(r - g.offset, -g.clip, g.clip) * g.scale).astype(np.float32)
        return self.history.reshape(self.N, -1), heights

    def labels(self, env) -> tuple[np.ndarray, np.ndarray]:
        """(N, n_student) the teacher's action as student actions, and (N,) whether it was finite (a row that
        is not labels nothing and is not acted on)."""
        obs, heights = self.observe(env)
        feed = {"obs_history": obs, **({"heights": heights} if heights is not None else {})}
        feed.update(self.state)
        out = self.session.run(self.outputs, feed)
        raw = out[0].astype(np.float64)
        for k, name in enumerate(self.contract.state_inputs, start=1):
            self.state[name] = out[k]
        ok = np.isfinite(raw).all(1)
        a = np.clip(np.where(ok[:, None], raw, 0.0), self.low, self.high)
        self.last_action[:] = a
        q = np.clip(self.default + self.scale * a, self.lower, self.upper)
        lab = np.empty((self.N, len(self.s_default)))
        lab[:, self.idx] = (q - self.s_default[self.idx]) / self.s_scale[self.idx]
        lab[:, self.held_idx] = self.held_actions
        return lab, ok

    # --- exact resume ------------------------------------------------------------------------
    def get_state(self) -> dict:
        return {"history": self.history.copy(), "last_action": self.last_action.copy(),
                **{f"state_{k}": v.copy() for k, v in self.state.items()}}

    def set_state(self, st: dict) -> None:
        self.history[...] = st["history"]
        self.last_action[...] = st["last_action"]
        for k in self.state:
            self.state[k] = np.ascontiguousarray(st[f"state_{k}"], dtype=np.float32)
