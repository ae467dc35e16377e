"""DAgger (pimd-train --teacher) on a synthetic unitree_rl_gym-form teacher (an LSTM with held arms and a
gait clock, exported by pimd-export): the teacher's batched observation and actions are the daemon's,
per env and across an episode reset; distillation converges on a small batch; the checkpoint records
the teacher and resumes exactly; the student exports with the teacher's clock."""
import dataclasses
import json

import numpy as np
import pytest
import torch

from foreign_policies import fourier_teacher, unitree_teacher
from pimd.contract import PolicyContract
from pimd.errors import PimdError
from pimd.export.checkpoint import make_checkpoint
from pimd.export.networks import PimActorCritic, PimDims
from pimd.export.pipeline import export_policy
from pimd.observation import ActionMap, Observer
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.train.config import DaggerConfig, EnvConfig, PpoConfig, TrainConfig
from pimd.train.env import TrainEnv
from pimd.train.runner import TRAIN_STATE_KEY, Runner
from pimd.train.teacher import BatchedTeacher, file_sha256, load_teacher_policy, student_contract
from pimd.train.tiles import build_terrain_world
from pimd.train.world import build_train_world


@pytest.fixture(scope="module")
def teacher_path(tmp_path_factory):
    return unitree_teacher(tmp_path_factory.mktemp("teacher"))


def test_student_contract_takes_the_teachers_clock_and_gains(teacher_path):
    robot = load_robot_config("h1")
    t = load_teacher_policy(teacher_path, robot).contract
    s = student_contract(PolicyContract.for_robot(robot, "pim"), t)
    assert [x.name for x in s.obs_terms][-1] == "gait_clock" and s.gait_period == t.gait_period == 0.8
    assert s.kind == "pim" and s.joint_names == robot.policy.joints and s.one_step_dim == 3 + 3 + 3 + 3 * 19 + 2
    gains = dict(zip(s.joint_names, zip(s.kp, s.kd)))
    assert gains["left_knee_joint"] == (200.0, 4.0) and gains["torso_joint"] == (300.0, 3.0)  # driven, held


@pytest.fixture(scope="module")
def gr1_teacher_path(tmp_path_factory):
    return fourier_teacher(tmp_path_factory.mktemp("gr1_teacher"))


@pytest.fixture(scope="module")
def pim_teacher_path(tmp_path_factory):
    """A pimd PIM policy (6 steps of history, heights), untrained, exported from its checkpoint."""
    folder = tmp_path_factory.mktemp("pim_teacher")
    c = PolicyContract.for_robot(load_robot_config("h1"), "pim")
    torch.manual_seed(0)
    model = PimActorCritic(PimDims(one_step=c.one_step_dim, history_length=c.history_length, n_actions=c.n_actions,
                                   critic_obs=300, n_heights=c.n_heights), c.history_order)
    torch.save(make_checkpoint(model, c), folder / "ck.pt")
    return export_policy(folder / "ck.pt", folder / "teacher").onnx_path


TEACHERS = {"unitree": ("h1", "teacher_path", "flat"), "fourier": ("gr1", "gr1_teacher_path", "flat"),
            "pim": ("h1", "pim_teacher_path", "curriculum")}


@pytest.mark.parametrize("form", list(TEACHERS))
def test_teacher_observation_and_actions_are_the_daemons(form, request):
    """Per env, the daemon's Observer (its joint order by name, clock from the start of walk, last action
    recorded by its ActionMap), its height encoding and a policy of its own, against the batched teacher;
    env 1's episode ends at step 4, where its clock, history, last action and LSTM state start again.
    unitree_rl_gym's form (H1: LSTM, clock, held arms), Fourier's (GR-1: feed-forward, per-joint action
    bounds, held ankle rolls), pimd's PIM (H1: 6 steps of history, heights, on the curriculum's tiles)."""
    robot_name, fixture, terrain = TEACHERS[form]
    teacher_path = request.getfixturevalue(fixture)
    robot = load_robot_config(robot_name)
    policy = load_teacher_policy(teacher_path, robot)
    tc = policy.contract
    student = student_contract(PolicyContract.for_robot(robot, "pim"), tc)
    N = 3
    env = TrainEnv(build_train_world(robot, build_terrain_world(terrain, levels=2), student),
                   EnvConfig(num_envs=N, nthread=1, terrain=terrain, terrain_levels=2, random_initial_episode_len=False),
                   seed=2)
    teacher = BatchedTeacher(policy, student, robot, N)
    env.reset_all()
    env.episode_limit[1] = 4
    observers = [Observer(tc, teacher.idx) for _ in range(N)]  # the env's q is in the student's joint order
    daemon_policies = [load_policy(teacher_path) for _ in range(N)]
    amap = ActionMap(tc, robot)
    student_observer = Observer(student)
    s_default, s_scale = np.asarray(student.default_joint_pos), np.asarray(student.action_scale)
    held = [student.joint_names.index(h.name) for h in tc.held_joints]
    rng = np.random.default_rng(0)
    restarted = 0
    for _ in range(9):
        kin = env.kin
        labels, ok = teacher.labels(env)
        assert ok.all()
        for k in range(N):
            o = observers[k]
            if env.episode_len[k] == 0:  # the daemon's start of walk
                o.reset()
                daemon_policies[k].reset()
            o.set_phase(env.episode_len[k] * env.dt)
            want = o.push(env.commands[k], kin["ang_vel"][k], kin["gravity"][k], kin["q"][k], kin["dq"][k])
            assert np.array_equal(teacher.history[k].reshape(-1), want)
            heights = None
            if tc.heights is not None:  # the daemon's encoding of the terrain around the base
                z = env.world.terrain.heightmap.around(kin["pos"], kin["yaw"], tc.heights.points())[k]
                heights = tc.heights.encode(z, kin["pos"][k, 2])
            q = amap.targets(daemon_policies[k].act(want.copy(), heights), record_into=o.last_action).copy()
            got = s_default[teacher.idx] + s_scale[teacher.idx] * labels[k, teacher.idx]
            assert np.abs(got - q).max() < 1e-5  # one batched ONNX call against N single ones
            assert np.allclose(s_default[held] + s_scale[held] * labels[k, held], [h.target for h in tc.held_joints])
        if env.episode_len[1] == 0 and restarted and tc.gait_period is not None:
            assert teacher.history[1, 0, -2:].tolist() == [0.0, 1.0]  # the clock's phase 0 again
        # the student's own observation, with its clock, is the daemon's too
        student_observer.last_action[:] = env.actions[0]
        student_observer.set_phase(env.episode_len[0] * env.dt)
        sw = student_observer.one_step_obs(env.commands[0], kin["ang_vel"][0], kin["gravity"][0], kin["q"][0],
                                           kin["dq"][0])
        assert np.array_equal(env._one_step(kin, noise=False)[0], sw)
        if student.has_term("gait_clock"):  # mirrored: the legs' phases swap
            assert np.array_equal(env.mirror.step(sw[None])[0, -2:], -sw[-2:])
        st = env.step(labels + rng.normal(0.0, 0.05, labels.shape))
        restarted += int(st.done[1])
    assert restarted == 1 and not st.done[[0, 2]].any()
    env.close()


def small(teacher, **kw) -> TrainConfig:
    return TrainConfig(robot="h1", seed=1, save_interval=0, torch_threads=1,
                       env=dataclasses.replace(EnvConfig(), num_envs=4, nthread=1),
                       ppo=dataclasses.replace(PpoConfig(), steps_per_env=12),
                       dagger=DaggerConfig(teacher=str(teacher), decay_iters=3, **kw))


def test_distillation_converges_records_the_teacher_and_resumes_exactly(teacher_path, tmp_path):
    r = Runner(small(teacher_path), tmp_path / "a", log=False)
    rows = [r.iterate() for _ in range(6)]
    loss = [row["distill_loss"] for row in rows]
    assert loss[-1] < loss[0] / 10, loss  # the loss on the states just visited, before learning from them
    assert [row["teacher_beta"] for row in rows[:4]] == pytest.approx([1.0, 2 / 3, 1 / 3, 0.0])
    assert rows[0]["teacher_share"] == 1.0 and rows[-1]["teacher_share"] == 0.0  # the student acts alone at the end
    ck_path = r.save(tmp_path / "a" / "model_6.pt")
    r.close()
    st = torch.load(ck_path, weights_only=True)[TRAIN_STATE_KEY]
    rec = st["teacher"]
    assert rec["sha256"] == file_sha256(teacher_path) and rec["path"] == str(teacher_path)
    assert PolicyContract.from_json(rec["contract"], "ck") == load_policy(teacher_path).contract
    assert json.loads(st["config"])["dagger"]["decay_iters"] == 3 and (rec["beta0"], rec["decay_iters"]) == (1.0, 3)
    # exact resume: 1 iteration, save, resume, 1 more == 2 straight
    a = Runner(small(teacher_path), tmp_path / "b", log=False)
    a.learn(2)
    b = Runner(small(teacher_path), tmp_path / "c", log=False)
    ck = b.learn(1)
    b.close()
    c = Runner.resume(ck, tmp_path / "c", log=False)
    c.learn(1)
    for k, v in a.model.state_dict().items():
        assert torch.equal(v, c.model.state_dict()[k]), k
    assert np.array_equal(a.env.backend.get_state(), c.env.backend.get_state())
    for k, v in a.teacher.get_state().items():
        assert np.array_equal(v, c.teacher.get_state()[k]), k
    a.close()
    c.close()
    # the student exports and runs with the teacher's clock
    res = export_policy(ck_path, tmp_path / "student")
    s = load_policy(res.onnx_path).contract
    assert res.report["passed"] and s.gait_period == 0.8 and s.has_term("gait_clock")


def test_resume_refuses_a_changed_teacher(teacher_path, tmp_path):
    r = Runner(small(teacher_path), tmp_path / "a", log=False)
    ck = r.save(tmp_path / "a" / "model_0.pt")
    r.close()
    swapped = unitree_teacher(tmp_path / "other", seed=5)
    teacher_path.with_suffix(".keep").write_bytes(teacher_path.read_bytes())
    try:
        teacher_path.write_bytes(swapped.read_bytes())
        with pytest.raises(PimdError, match="not the file .* was distilled from"):
            Runner.resume(ck, tmp_path / "b", log=False)
    finally:
        teacher_path.write_bytes(teacher_path.with_suffix(".keep").read_bytes())
