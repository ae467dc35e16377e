"""N robots as one batch: actions -> PD targets -> one control period of physics -> observations,
rewards, terminations, resets. Everything is a numpy operation over the batch.

Observations follow the policy contract exactly as the daemon builds them (pimd.observation's
BatchStep, the Observer's arithmetic): one step = the contract's terms (commands, base angular
velocity, projected gravity, q - q_default, dq, last action, and the gait clock of the time since
the episode started where the contract has one), scaled and clipped; history in the contract's
order, filled with the first step after a reset; heights
encoded with HeightGrid's offset, clip and scale. Joint targets = default + scale * clip(a),
inside the soft limits (as the daemon's ActionMap), and inside the action curriculum's range."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pimd.errors import ConfigError
from pimd.observation import BatchStep, push_history
from pimd.perception.sampler import FillConfig
from pimd.train import rewards as R
from pimd.train.config import EnvConfig
from pimd.train.mirror import LIN_SIGNS, Mirror
from pimd.train.physics import PhysicsBackend, make_backend
from pimd.train.world import TrainWorld

ARM_KEYS, WAIST_KEYS, HIP_KEYS = ("shoulder", "elbow", "wrist"), ("waist", "torso"), ("hip_roll", "hip_yaw")
LIN_VEL_SCALE = 2.0  # critic and estimator target (HIMLoco's obs scale)
PUSH_SCALE = 0.01  # critic sees the push force in hundreds of newtons
N_PRIV_EXTRA = 3 + 3 + 2 + 1 + 1 + 1  # lin vel, push, contacts, friction, added mass, base height


def quat_rot(q: np.ndarray) -> np.ndarray:
    """(N, 4) wxyz -> (N, 3, 3) rotation matrices."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def quat_yaw_mul(yaw: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(k, 4) quaternions: a rotation by `yaw` about world z, then (before it) q."""
    c, s = np.cos(yaw / 2), np.sin(yaw / 2)
    w, x, y, z = q
    return np.stack([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w], axis=1)


@dataclass
class Obs:
    history: np.ndarray  # (N, H * one_step) float32, what the actor and estimator see
    heights: np.ndarray  # (N, n_heights) float32, noisy
    critic: np.ndarray  # (N, critic_dim) float32, privileged and noise-free


@dataclass
class Step:
    obs: Obs
    reward: np.ndarray  # (N,)
    done: np.ndarray  # (N,) bool
    timeout: np.ndarray  # (N,) bool: ended by the time limit (bootstrapped)
    next_vel: np.ndarray  # (N, 3) base linear velocity after the step (m/s, base frame)
    next_target: np.ndarray  # (N, one_step) the estimator target network's input after the step


class TrainEnv:
    def __init__(self, world: TrainWorld, cfg: EnvConfig, seed: int = 0, backend: PhysicsBackend | None = None):
        self.world, self.cfg = world, cfg
        c = world.contract
        self.contract = c
        self.N = N = cfg.num_envs
        self.n = world.n_policy
        self.substeps = c.decimation
        self.dt = c.dt
        period = world.model.opt.timestep * c.decimation
        if abs(period - c.dt) > 1e-9:  # else rewards, timers and the contract's dt describe another rate
            raise ConfigError(f"env.physics_dt {world.model.opt.timestep:g}: {c.decimation} physics steps a control "
                              f"period make {period:g} s, the policy contract's dt is {c.dt:g} s "
                              f"(use {c.dt / c.decimation:g})")
        self.rng = np.random.default_rng(seed)
        self.backend = backend or make_backend(world, cfg, self.substeps)
        self.mirror = Mirror.build(world.model, c)
        self.one_step = c.one_step_dim
        self.H = c.history_length
        self.grid = c.heights
        self.points = self.grid.points()
        d = self.points[:, None, :2] - self.points[None, :, :2]
        self._grid_dist = np.hypot(d[..., 0], d[..., 1])
        self._grid_near = (np.abs(d) <= FillConfig().neighbourhood_m + 1e-9).all(-1)  # the daemon's fill square
        self.critic_dim = self.one_step + N_PRIV_EXTRA + self.grid.size
        self.mirror.with_critic(*self._critic_mirror())
        names = c.joint_names
        pa = world.policy_act
        self.q_idx, self.v_idx = world.qpos_adr[pa], world.dof_adr[pa]
        self.default = np.asarray(c.default_joint_pos)
        self.scale = np.asarray(c.action_scale)
        self.step_obs = BatchStep(c)
        rob = world.robot
        margin = rob.safety.soft_limit_margin
        lo = np.array([rob.limits[j].lower for j in names])
        hi = np.array([rob.limits[j].upper for j in names])
        self.target_lo, self.target_hi = lo + margin, hi - margin
        self.curriculum_joints = np.array([k for k, j in enumerate(names) if any(s in j for s in ARM_KEYS + WAIST_KEYS)], dtype=np.int64)
        self.action_range = 1.0
        mid, half = (lo + hi) / 2, (hi - lo) / 2 * cfg.soft_pos_limit
        self.rparams = R.RewardParams(
            kp=world.kp[pa], q_default=self.default, pos_lower=mid - half, pos_upper=mid + half,
            vel_limit=np.array([rob.limits[j].velocity for j in names]), effort=world.effort[pa],
            arm=np.array([k for k, j in enumerate(names) if any(s in j for s in ARM_KEYS)], dtype=np.int64),
            hip=np.array([k for k, j in enumerate(names) if any(s in j for s in HIP_KEYS)], dtype=np.int64),
            waist=np.array([k for k, j in enumerate(names) if any(s in j for s in WAIST_KEYS)], dtype=np.int64),
            height_target=world.spawn_z, d_min=self._default_feet_distance() * 0.8,
            force_threshold=float(world.model.body_subtreemass[world.base_body]) * 9.81)
        self.noise = self._noise_vector()
        self.max_len = int(round(cfg.episode_s / self.dt))
        self._alloc()

    # --- setup helpers -------------------------------------------------------------------
    def _default_feet_distance(self) -> float:
        import mujoco
        d = mujoco.MjData(self.world.model)
        d.qpos[:] = self.world.qpos0
        mujoco.mj_kinematics(self.world.model, d)
        y = d.xpos[self.world.foot_bodies, 1]
        return float(abs(y[0] - y[1]))

    def _noise_vector(self) -> np.ndarray:
        nz = self.cfg.obs_noise
        per = {"commands": 0.0, "base_ang_vel": nz.ang_vel, "projected_gravity": nz.gravity,
               "joint_pos": nz.joint_pos, "joint_vel": nz.joint_vel, "last_action": 0.0, "gait_clock": 0.0}
        v = np.concatenate([np.full(t.dim, per[t.name]) for t in self.contract.obs_terms])
        return (v * self.step_obs.scale).astype(np.float32)

    def _critic_mirror(self) -> tuple[np.ndarray, np.ndarray]:
        m, o = self.mirror, self.one_step
        perm = list(m.step_perm) + [o, o + 1, o + 2, o + 3, o + 4, o + 5, o + 7, o + 6, o + 8, o + 9, o + 10]
        sign = list(m.step_sign) + list(LIN_SIGNS) * 2 + [1.0] * 5
        base = o + N_PRIV_EXTRA
        perm += list(base + m.height_perm)
        sign += [1.0] * self.grid.size
        return np.array(perm), np.array(sign)

    def _alloc(self) -> None:
        N, n, nu = self.N, self.n, self.world.model.nu
        f = np.zeros
        self.commands = f((N, 3))
        self.command_timer = f(N)
        self.actions = f((N, n))
        self.last_actions = f((N, n))
        self.last_last_actions = f((N, n))
        self.ctrl = np.tile(self.world.default_q, (N, 1))
        self.dq_prev = f((N, n))
        self.contact_prev = np.zeros((N, 2), dtype=bool)
        self.episode_len = np.zeros(N, dtype=np.int64)
        self.episode_limit = np.full(N, self.max_len, dtype=np.int64)  # the time-out, in steps
        self.episode_return = f(N)
        self.episode_terms: dict[str, np.ndarray] = {k: f(N) for k, w in self.cfg.reward_weights.items() if w != 0.0}
        self.history = np.zeros((N, self.H, self.one_step), dtype=np.float32)
        self.fresh = np.ones(N, dtype=bool)
        self.push_timer = f(N)
        self.push_left = np.zeros(N, dtype=np.int64)
        self.push_force = f((N, 3))
        self.friction = np.ones(N)
        self.added_mass = f(N)
        self.strength = np.ones((N, nu))
        self.delay = np.zeros(N, dtype=np.int64)
        self.h_z_offset = f(N)
        self.h_xy_offset = f((N, 2))
        self.h_dilation = f(N)
        self.level = np.zeros(N, dtype=np.int64)
        self.kind = np.arange(N) % len(self.world.terrain.kinds)
        self.origin = f((N, 2))
        self.finished: list[tuple[float, int]] = []  # (return, length) of episodes ended since the last read
        self.finished_terms: dict[str, list[float]] = {k: [] for k in self.episode_terms}

    # --- state for exact resume ----------------------------------------------------------------
    _STATE_KEYS = ("commands", "command_timer", "actions", "last_actions", "last_last_actions", "ctrl", "dq_prev",
                   "contact_prev", "episode_len", "episode_limit", "episode_return", "history", "fresh", "push_timer", "push_left",
                   "push_force", "friction", "added_mass", "strength", "delay", "h_z_offset", "h_xy_offset",
                   "h_dilation", "level", "kind", "origin")

    def get_state(self) -> dict:
        st = {k: getattr(self, k).copy() for k in self._STATE_KEYS}
        st["physics"] = self.backend.get_state()
        st["episode_terms"] = {k: v.copy() for k, v in self.episode_terms.items()}
        st["rng"] = self.rng.bit_generator.state
        st["action_range"] = self.action_range
        return st

    def set_state(self, st: dict) -> None:
        st = {"episode_limit": self.max_len, **st}  # checkpoints from before the random first time-outs
        for k in self._STATE_KEYS:
            getattr(self, k)[...] = st[k]
        self.backend.set_state(st["physics"])
        for k, v in st["episode_terms"].items():
            self.episode_terms[k][...] = v
        self.rng.bit_generator.state = st["rng"]
        self.action_range = float(st["action_range"])
        self.backend.set_params(np.arange(self.N), self.friction, self.added_mass, self.strength)
        self.kin = self._kinematics()

    # --- resets ----------------------------------------------------------------------------------
    def reset_all(self) -> Obs:
        idx = np.arange(self.N)
        if self.world.terrain.mode == "curriculum":
            self.level[:] = self.rng.integers(0, min(self.cfg.init_level_max, self.world.terrain.levels - 1) + 1, self.N)
        self._reset(idx, curriculum=False)
        if self.cfg.random_initial_episode_len:  # HIMLoco's init_at_random_ep_len: else every env times out together
            self.episode_limit[:] = self.rng.integers(1, self.max_len + 1, self.N)
        return self._observe(self._kinematics())

    def _reset(self, idx: np.ndarray, curriculum: bool = True) -> None:
        k, rng, w, rc = len(idx), self.rng, self.world, self.cfg.randomization
        if k == 0:
            return
        terr = w.terrain
        if terr.mode == "curriculum" and curriculum:
            self._update_levels(idx)
        cx, cy = terr.tile_centre(self.level[idx], self.kind[idx])
        jitter = rng.uniform(-0.5, 0.5, (k, 2)) * (terr.mode == "curriculum")
        yaw = rng.uniform(-np.pi, np.pi, k)
        qpos = np.tile(w.qpos0, (k, 1))
        qpos[:, 0], qpos[:, 1] = cx + jitter[:, 0], cy + jitter[:, 1]
        ground = terr.centre_height[self.level[idx], self.kind[idx]] if terr.mode == "curriculum" else 0.0
        qpos[:, 2] = w.spawn_z + ground
        qpos[:, 3:7] = quat_yaw_mul(yaw, w.qpos0[3:7])
        qpos[:, w.qpos_adr] += rng.uniform(-rc.joint_noise, rc.joint_noise, (k, w.model.nu))
        qvel = np.zeros((k, w.model.nv))
        qvel[:, :2] = rng.uniform(-rc.init_velocity, rc.init_velocity, (k, 2))
        self.backend.reset(idx, qpos, qvel)
        self.origin[idx] = qpos[:, :2]
        self.friction[idx] = rng.uniform(*rc.friction, k)
        self.added_mass[idx] = rng.uniform(*rc.added_mass, k)
        self.strength[idx] = rng.uniform(*rc.motor_strength, (k, w.model.nu))
        self.delay[idx] = rng.integers(rc.delay_substeps[0], rc.delay_substeps[1] + 1, k)
        self.backend.set_params(idx, self.friction[idx], self.added_mass[idx], self.strength[idx])
        hn = self.cfg.height_noise
        self.h_z_offset[idx] = rng.uniform(-hn.z_offset, hn.z_offset, k)
        self.h_xy_offset[idx] = rng.uniform(-hn.xy_offset, hn.xy_offset, (k, 2))
        self.h_dilation[idx] = rng.uniform(0, hn.dilation_radius, k) * (rng.random(k) < hn.dilation_fraction)
        self._resample_commands(idx)
        self.push_timer[idx] = rng.uniform(*rc.push_interval_s, k)
        self.push_left[idx] = 0
        self.push_force[idx] = 0.0  # else the critic's first look at the new episode shows the old one's push
        for a in (self.actions, self.last_actions, self.last_last_actions, self.dq_prev):
            a[idx] = 0.0
        self.ctrl[idx] = w.default_q
        self.contact_prev[idx] = False
        self.episode_len[idx] = 0
        self.episode_limit[idx] = self.max_len
        self.episode_return[idx] = 0.0
        for v in self.episode_terms.values():
            v[idx] = 0.0
        self.fresh[idx] = True

    def _update_levels(self, idx: np.ndarray) -> None:
        terr = self.world.terrain
        pos = self.backend.qpos()[idx, :2]
        dist = np.linalg.norm(pos - self.origin[idx], axis=1)
        up = dist > terr.params.size / 2
        down = (dist < np.linalg.norm(self.commands[idx, :2], axis=1) * self.cfg.episode_s * 0.5) & ~up
        lv = self.level[idx] + up.astype(np.int64) - down.astype(np.int64)
        solved = lv >= terr.levels
        lv[solved] = self.rng.integers(0, terr.levels, int(solved.sum()))
        self.level[idx] = np.maximum(lv, 0)

    def _resample_commands(self, idx: np.ndarray) -> None:
        cc, rng, k = self.cfg.commands, self.rng, len(idx)
        cmd = np.stack([rng.uniform(*cc.lin_x, k), rng.uniform(*cc.lin_y, k), rng.uniform(*cc.yaw, k)], 1)
        cmd[np.linalg.norm(cmd[:, :2], axis=1) < cc.min_speed, :2] = 0.0
        cmd[rng.random(k) < cc.standing_fraction] = 0.0
        self.commands[idx] = cmd
        self.command_timer[idx] = cc.resample_s

    # --- one control step -----------------------------------------------------------------------
    def targets(self, actions: np.ndarray) -> np.ndarray:
        c = self.contract
        q = self.default + self.scale * np.clip(actions, -c.action_clip, c.action_clip)
        q = np.clip(q, self.target_lo, self.target_hi)
        j, f = self.curriculum_joints, self.action_range
        if len(j) and f < 1.0:
            d = self.default[j]
            q[:, j] = np.clip(q[:, j], d - f * (d - self.target_lo[j]), d + f * (self.target_hi[j] - d))
        return q

    def step(self, actions: np.ndarray) -> Step:
        N, rc, w = self.N, self.cfg.randomization, self.world
        self.last_last_actions[:] = self.last_actions
        self.last_actions[:] = self.actions
        self.actions[:] = np.clip(actions, -self.contract.action_clip, self.contract.action_clip)
        q_target = self.targets(self.actions)
        new_ctrl = self.ctrl.copy()
        new_ctrl[:, w.policy_act] = q_target
        late = np.arange(self.substeps)[None, :] < self.delay[:, None]  # the new targets arrive late
        ctrl = np.where(late[..., None], self.ctrl[:, None, :], new_ctrl[:, None, :])
        self.ctrl[:] = new_ctrl
        xfrc = np.zeros((N, 6))
        pushing = self.push_left > 0
        xfrc[pushing, :3] = self.push_force[pushing]
        self.push_left[pushing] -= 1
        self.backend.step(ctrl, xfrc)
        self.episode_len += 1
        kin = self._kinematics()
        rs = self._reward_state(kin, q_target)
        reward, parts = R.compute(rs, self.rparams, self.cfg.reward_weights)
        qpos, qvel = self.backend.qpos(), self.backend.qvel()
        bad = ~np.isfinite(qpos).all(1) | ~np.isfinite(qvel).all(1) | (np.abs(qvel).max(1) > 100.0)
        if bad.any():  # a blown-up env's step earns 0: one NaN reward would turn the whole batch's advantages NaN
            reward = np.where(bad, 0.0, reward)
            parts = {k: np.where(bad, 0.0, v) for k, v in parts.items()}
        if self.cfg.only_positive_rewards:
            reward = np.maximum(reward, 0.0)
        self.episode_return += reward
        for k, v in parts.items():
            self.episode_terms[k] += v
        ground = w.terrain.heightmap.height(qpos[:, 0], qpos[:, 1])
        tilt = kin["gravity"][:, 2] > -np.cos(w.robot.safety.max_tilt_rad)
        low = qpos[:, 2] - ground < w.robot.safety.base_height_min
        timeout = self.episode_len >= self.episode_limit
        done = tilt | low | bad | timeout
        timeout &= ~(tilt | low | bad)
        self.dq_prev[:] = kin["dq"]
        self.contact_prev[:] = rs.contact
        next_vel = np.where(bad[:, None], 0.0, kin["lin_vel"])  # and no NaN estimator target
        clean = self._one_step(kin, noise=False)
        next_target = np.concatenate([clean[:, 3:], next_vel * LIN_VEL_SCALE], axis=1).astype(np.float32)
        next_target[bad] = 0.0
        # schedules
        self.command_timer -= self.dt
        self._resample_commands(np.flatnonzero(self.command_timer <= 0))
        self.push_timer -= self.dt
        start = (self.push_timer <= 0) & (self.push_left == 0)
        if start.any():
            i = np.flatnonzero(start)
            ang = self.rng.uniform(-np.pi, np.pi, len(i))
            mag = self.rng.uniform(0, rc.push_force, len(i))
            self.push_force[i] = np.stack([np.cos(ang) * mag, np.sin(ang) * mag, np.zeros(len(i))], 1)
            self.push_left[i] = np.round(self.rng.uniform(*rc.push_duration_s, len(i)) / self.dt).astype(np.int64)
            self.push_timer[i] = self.rng.uniform(*rc.push_interval_s, len(i))
        self.push_force[self.push_left == 0] = 0.0
        ended = np.flatnonzero(done)
        for i in ended:
            self.finished.append((float(self.episode_return[i]), int(self.episode_len[i])))
            for k, v in self.episode_terms.items():
                self.finished_terms[k].append(float(v[i]) / max(self.episode_len[i] * self.dt, 1e-9))
        self._reset(ended)
        if len(ended):
            kin = self._kinematics()
        return Step(self._observe(kin), reward, done, timeout, next_vel, next_target)

    # --- what the sensors and the state say ---------------------------------------------------
    def _kinematics(self) -> dict:
        qpos, qvel = self.backend.qpos(), self.backend.qvel()
        quat = qpos[:, 3:7]
        rot = quat_rot(quat)
        return {
            "pos": qpos[:, :3], "quat": quat, "rot": rot,
            "lin_vel": np.einsum("nji,nj->ni", rot, qvel[:, :3]),
            "ang_vel": qvel[:, 3:6].copy(),
            "gravity": -rot[:, 2, :],
            "yaw": np.arctan2(rot[:, 1, 0], rot[:, 0, 0]),
            "q": qpos[:, self.q_idx], "dq": qvel[:, self.v_idx],
        }

    def _reward_state(self, kin: dict, q_target: np.ndarray) -> R.RewardState:
        w, sd = self.world, self.backend.sensors()
        lay, N = w.sensors, self.N
        pa = w.policy_act
        pts = sd[:, lay.foot_points].reshape(N, 2, 5, 3)
        ground = w.terrain.heightmap.height(pts[..., 0], pts[..., 1])
        force = -sd[:, lay.contact].reshape(N, 2, 3)
        contact = force[:, :, 2] > self.cfg.feet_contact_threshold
        return R.RewardState(
            cmd=self.commands, lin_vel=kin["lin_vel"], ang_vel=kin["ang_vel"], gravity=kin["gravity"],
            q=kin["q"], dq=kin["dq"], dq_prev=self.dq_prev, q_target=q_target, tau=sd[:, lay.torque][:, pa],
            actions=self.actions, last_actions=self.last_actions,
            last_last_actions=self.last_last_actions,
            base_height=kin["pos"][:, 2] - pts[:, :, 1, 2].mean(axis=1), feet_points=pts, feet_ground=ground,
            feet_vel=sd[:, lay.foot_vel].reshape(N, 2, 3), feet_force=force, contact=contact,
            first_contact=contact & ~self.contact_prev, yaw=kin["yaw"], dt=self.dt)

    def clock_time(self) -> np.ndarray:
        """(N,) seconds since each env's episode started: its gait clock's time (the daemon's, since walk started)."""
        return self.episode_len * self.dt

    def _one_step(self, kin: dict, noise: bool) -> np.ndarray:
        o = self.step_obs.scaled(self.commands, kin["ang_vel"], kin["gravity"], kin["q"], kin["dq"], self.actions,
                                 self.clock_time())
        if noise:
            o += self.noise * self.rng.uniform(-1, 1, o.shape).astype(np.float32)
        return self.step_obs.clip(o)

    def terrain_heights(self, kin: dict, noisy: bool) -> np.ndarray:
        """(N, n_heights) terrain z at the grid points around each base (yaw-aligned)."""
        hm = self.world.terrain.heightmap
        if not noisy:
            return hm.around(kin["pos"], kin["yaw"], self.points)
        # the noisy map: drifted in xy, dilated on some episodes, offset in z, jittered, with holes
        z = hm.around(kin["pos"], kin["yaw"], self.points, self.h_xy_offset, self.h_dilation)
        hn = self.cfg.height_noise
        z = z + self.h_z_offset[:, None] + self.rng.uniform(-hn.jitter, hn.jitter, z.shape)
        holes = self.rng.random(z.shape) < hn.hole_probability
        return self._fill_holes(z, holes) if holes.any() else z

    def _fill_holes(self, z: np.ndarray, holes: np.ndarray) -> np.ndarray:
        """Holes filled as the daemon's sampler fills unmeasured cells (FillConfig's min rule): the lowest
        measured height in the square neighbourhood, else the nearest measured one; an env whose heights
        are all holes reads their mean."""
        env, cell = np.nonzero(holes & ~holes.all(1, keepdims=True))
        measured = ~holes[env]  # (k, cells)
        dist = self._grid_dist[cell]
        near = np.where(measured & self._grid_near[cell], z[env], np.inf).min(1)
        nearest = z[env, np.where(measured, dist, np.inf).argmin(1)]
        out = z.copy()
        out[env, cell] = np.where(np.isfinite(near), near, nearest)
        lost = holes.all(1)
        out[lost] = z[lost].mean(1, keepdims=True)
        return out

    def _encode(self, z: np.ndarray, base_z: np.ndarray) -> np.ndarray:
        g = self.grid
        return (np.clip(z - base_z[:, None] - g.offset, -g.clip, g.clip) * g.scale).astype(np.float32)

    def _observe(self, kin: dict) -> Obs:
        self.kin = kin  # the state the observations describe (a teacher's observation reads it too)
        step = self._one_step(kin, noise=True)
        h = self.history
        push_history(h, step, self.contract.history_order == "newest_first", self.fresh)
        self.fresh[:] = False
        base_z = kin["pos"][:, 2]
        heights = self._encode(self.terrain_heights(kin, noisy=True), base_z)
        clean_h = self._encode(self.terrain_heights(kin, noisy=False), base_z)
        ground = self.world.terrain.heightmap.height(kin["pos"][:, 0], kin["pos"][:, 1])
        contact = self.contact_prev.astype(np.float32)
        critic = np.concatenate([
            self._one_step(kin, noise=False), kin["lin_vel"] * LIN_VEL_SCALE, self.push_force * PUSH_SCALE, contact,
            self.friction[:, None], self.added_mass[:, None] * 0.2, (base_z - ground)[:, None], clean_h], axis=1)
        return Obs(h.reshape(self.N, -1).copy(), heights, critic.astype(np.float32))

    def pop_finished(self) -> tuple[list[tuple[float, int]], dict[str, list[float]]]:
        out, terms = self.finished, self.finished_terms
        self.finished, self.finished_terms = [], {k: [] for k in self.episode_terms}
        return out, terms

    def mean_level(self) -> float:
        return float(self.level.mean()) if self.world.terrain.mode == "curriculum" else 0.0

    def close(self) -> None:
        self.backend.close()
