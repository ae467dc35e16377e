"""The training loop: collect T steps from N envs, PPO update (estimator frozen), then the
estimator update on the same trajectories; action curriculum, CSV log, progress line,
checkpoints that pimd-export reads and that resume a run exactly. With a teacher (dagger.teacher)
the PPO update is DAgger's instead: the teacher acts with a decaying probability, the student
otherwise, and the student's action mean learns the teacher's action on every state visited."""
from __future__ import annotations

import csv
import json
import math
import sys
import time
import warnings
from collections import deque
from pathlib import Path

import numpy as np
import torch

from pimd.contract import PolicyContract
from pimd.errors import PimdError
from pimd.export.checkpoint import make_checkpoint
from pimd.export.networks import HimEstimator, PimActorCritic, PimDims
from pimd.robot_config import load_robot_config
from pimd.runtime import torch_archive_kind
from pimd.train.config import TrainConfig, with_overrides
from pimd.train.dagger import Distiller
from pimd.train.env import Obs, TrainEnv
from pimd.train.estimator import EstimatorTrainer
from pimd.train.fast_elu import use_fast_elu
from pimd.train.ppo import PPO, Storage
from pimd.train.precision import check, native_bf16, use_bf16_hidden
from pimd.train.teacher import BatchedTeacher, file_sha256, load_teacher_policy, student_contract
from pimd.train.tiles import build_terrain_world
from pimd.train.world import build_train_world
from pimd.typed_config import from_dict, to_dict

TRAIN_STATE_KEY = "pimd_train_state"
LOG_COLUMNS = ("iteration", "wall_s", "cpu_s", "samples", "iters_per_s", "samples_per_s", "mean_reward", "mean_episode_length",
               "terrain_level", "action_range", "estimator_vel_loss", "estimator_swap_loss", "him_vel_loss",
               "surrogate", "value", "entropy", "sym_policy", "sym_value", "kl", "learning_rate", "action_std",
               "collect_s", "learn_s", "teacher_beta", "teacher_share", "distill_loss", "distill_loss_fit")
# plus one column per reward term: its mean weighted value per second over the episodes ended in the iteration


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))


def training_device(name: str) -> torch.device:
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise PimdError(f"device '{name}': not a torch device (use 'cpu' or 'cuda[:N]')") from None
    if dev.type not in ("cpu", "cuda"):
        raise PimdError(f"device '{name}': pimd-train runs on 'cpu' or 'cuda[:N]'")
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise PimdError(f"device '{name}': this torch ({torch.__version__}) sees no CUDA GPU")
    if dev.type == "cuda" and (dev.index or 0) >= torch.cuda.device_count():
        raise PimdError(f"device '{name}': this machine has {torch.cuda.device_count()} CUDA GPU(s)")
    return dev


def _to_torch(tree):
    if isinstance(tree, dict):
        return {k: _to_torch(v) for k, v in tree.items()}
    if isinstance(tree, np.ndarray):
        return torch.from_numpy(tree.copy())
    return tree


def _to_numpy(tree):
    if isinstance(tree, dict):
        return {k: _to_numpy(v) for k, v in tree.items()}
    if isinstance(tree, torch.Tensor):
        return tree.numpy()
    return tree


class Runner:
    def __init__(self, cfg: TrainConfig, out_dir: str | Path, *, log: bool = True):
        self.cfg, self.out = cfg, Path(out_dir)
        torch.set_num_threads(cfg.torch_threads)
        torch.set_flush_denormal(True)  # denormal activations/optimiser moments make CPU matmuls ~10x slower
        self.device = training_device(cfg.device)
        check(cfg.matmul_precision, self.device)
        torch.manual_seed(cfg.seed)  # seeds the CUDA generators too
        robot = load_robot_config(cfg.robot, cfg.variant)
        self.contract = PolicyContract.for_robot(robot, "pim", gains=cfg.gains)
        teacher = None
        if cfg.dagger.teacher is not None:
            teacher = load_teacher_policy(cfg.dagger.teacher, robot)
            self.contract = student_contract(self.contract, teacher.contract, f"--teacher {cfg.dagger.teacher}")
        terrain = build_terrain_world(cfg.env.terrain, levels=cfg.env.terrain_levels)
        self.world = build_train_world(robot, terrain, self.contract, timestep=cfg.env.physics_dt)
        self.env = TrainEnv(self.world, cfg.env, seed=cfg.seed)
        c, e = self.contract, self.env
        self.dims = PimDims(one_step=c.one_step_dim, history_length=c.history_length, n_actions=c.n_actions,
                            critic_obs=e.critic_dim, n_heights=c.n_heights)
        self.model = self._networks(PimActorCritic(self.dims, c.history_order, init_std=cfg.ppo.init_std))
        self.ppo = PPO(self.model, cfg.ppo, e.mirror)
        self.est = EstimatorTrainer(self.model.estimator, cfg.estimator, e.mirror, uses_heights=True)
        self.him = None
        if cfg.estimator.shadow_him:
            blind = self._networks(HimEstimator(PimDims(c.one_step_dim, c.history_length, c.n_actions, e.critic_dim,
                                                        n_heights=0)))
            self.him = EstimatorTrainer(blind, cfg.estimator, e.mirror, uses_heights=False)
        T, N = cfg.ppo.steps_per_env, cfg.env.num_envs
        self.storage = Storage.empty(T, N, c.obs_history_dim, c.n_heights, e.critic_dim, c.n_actions, c.one_step_dim,
                                     device=self.device)
        self.teacher = self.distiller = None
        if teacher is not None:
            self.teacher = BatchedTeacher(teacher, c, robot, N)
            self.teacher_record = {"path": str(cfg.dagger.teacher), "sha256": file_sha256(cfg.dagger.teacher),
                                   "contract": teacher.contract.to_json(), "beta0": cfg.dagger.beta0,
                                   "decay_iters": cfg.dagger.decay_iters}
            self.distiller = Distiller(self.model, cfg.dagger, self.device)
            self.labels = torch.zeros(T, N, c.n_actions, device=self.device)
            self.label_ok = torch.zeros(T, N, device=self.device)
            self.teacher_acted = 0
        self.iteration = 0
        self.samples = 0
        self.wall = 0.0
        self.cpu = 0.0  # CPU seconds of all the process's threads: compares runs that shared a machine
        self.rewards: deque[float] = deque(maxlen=100)
        self.lengths: deque[float] = deque(maxlen=100)
        self.obs: Obs = e.reset_all()
        self.log = log
        if log and cfg.matmul_precision == "bf16":
            print(f"networks: hidden layers in bf16 ({native_bf16(self.device)})", file=sys.stdout, flush=True)
        if log and cfg.env.physics == "warp":
            print("MuJoCo Warp compiles its kernels at the first step unless they are in Warp's cache "
                  "(about a minute on 2 CPU cores)", file=sys.stdout, flush=True)
        self.last: dict[str, float] = {}

    def _networks(self, model: torch.nn.Module) -> torch.nn.Module:
        """`model` as trained here: the fast ELU, the run's matmul precision, on the training device (before the
        optimisers take its parameters)."""
        use_fast_elu(model)
        if self.cfg.matmul_precision == "bf16":
            use_bf16_hidden(model)
        return model.to(self.device)

    # --- one iteration -------------------------------------------------------------------
    def _action_range(self) -> float:
        n = self.cfg.action_curriculum_iters
        if self.teacher is not None:  # the teacher's targets (its held arms too) are followed as they are
            return 1.0
        return 1.0 if n <= 0 else min(1.0, self.iteration / n)

    def collect(self) -> None:
        # One env batch is too small to share across threads, and torch's idle workers spin on the cores the
        # physics threads need: on one torch thread collection ran at 0.83 of the bare physics rate, on two at
        # 0.80 (bench/train_throughput.py, 3 alternating runs each)
        torch.set_num_threads(1)
        try:
            self._collect()
        finally:
            torch.set_num_threads(self.cfg.torch_threads)
        s = self.storage
        if self.teacher is not None:  # no PPO update: no values or returns
            return
        with torch.no_grad():  # the critic on the whole iteration: no physics runs now, so on all threads
            self.ppo.values(s)
            last = self.model.critic(self._dev(self.obs.critic)).squeeze(-1)
        self.ppo.returns(s, last)

    def _dev(self, x: np.ndarray) -> torch.Tensor:
        return _t(x).to(self.device)

    def _collect(self) -> None:
        s, e, d = self.storage, self.env, self._dev
        beta = self.cfg.dagger.beta(self.iteration)
        self.teacher_acted = 0
        for t in range(s.history.shape[0]):
            o = self.obs
            h, hts, cr = d(o.history), d(o.heights), d(o.critic)
            a, lp, mu, sigma = self.ppo.act(h, hts)
            act = a.cpu().numpy().astype(np.float64)
            if self.teacher is not None:
                label, ok = self.teacher.labels(e)
                self.labels[t], self.label_ok[t] = d(label), d(ok)
                teach = (torch.rand(e.N) < beta).numpy() & ok
                act[teach] = label[teach]
                self.teacher_acted += int(teach.sum())
            st = e.step(act)
            s.history[t], s.heights[t], s.critic[t], s.actions[t] = h, hts, cr, a
            s.rewards[t], s.dones[t], s.timeouts[t], s.log_probs[t] = d(st.reward), d(st.done), d(st.timeout), lp
            s.mu[t], s.sigma[t] = mu, sigma
            s.next_vel[t], s.next_target[t] = d(st.next_vel), d(st.next_target)
            self.obs = st.obs

    def iterate(self) -> dict[str, float]:
        t0, c0 = time.perf_counter(), time.process_time()
        self.env.action_range = self._action_range()
        self.collect()
        t1 = time.perf_counter()
        s = self.storage
        if self.teacher is not None:
            labels = self.labels.reshape(-1, self.labels.shape[-1])
            stats = {"teacher_beta": self.cfg.dagger.beta(self.iteration),
                     "teacher_share": self.teacher_acted / s.rewards.numel(),
                     **self.distiller.update(s.flat("history"), s.flat("heights"), labels, self.label_ok.reshape(-1))}
        else:
            stats = self.ppo.update(s)
        args = (s.flat("history"), s.flat("heights"), s.flat("next_vel"), s.flat("next_target"))
        est = self.est.update(*args)
        him = self.him.update(*args) if self.him is not None else {"vel_loss": float("nan")}
        t2 = time.perf_counter()
        finished, terms = self.env.pop_finished()
        for ret, ln in finished:
            self.rewards.append(ret)
            self.lengths.append(ln)
        n = s.rewards.numel()
        self.iteration += 1
        self.samples += n
        self.wall += t2 - t0
        self.cpu += time.process_time() - c0
        row = {
            "iteration": self.iteration, "wall_s": round(self.wall, 3), "cpu_s": round(self.cpu, 3), "samples": self.samples,
            "iters_per_s": 1.0 / (t2 - t0), "samples_per_s": n / (t2 - t0),
            "mean_reward": float(np.mean(self.rewards)) if self.rewards else float("nan"),
            "mean_episode_length": float(np.mean(self.lengths)) if self.lengths else float("nan"),
            "terrain_level": self.env.mean_level(), "action_range": self.env.action_range,
            "estimator_vel_loss": est["vel_loss"], "estimator_swap_loss": est["swap_loss"], "him_vel_loss": him["vel_loss"],
            **stats, "learning_rate": self.ppo.lr, "action_std": float(self.ppo.std().mean().detach()),
            "collect_s": t1 - t0, "learn_s": t2 - t1,
            **{f"rew_{k}": float(np.mean(v)) if v else float("nan") for k, v in terms.items()},
        }
        self.last = row
        return row

    # --- the loop, logs, checkpoints --------------------------------------------------------
    def learn(self, iterations: int, time_limit_s: float | None = None) -> Path:
        """Run `iterations` more iterations, or stop after the one that passes `time_limit_s` of wall time."""
        self.out.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        log_path = self.out / "log.csv"
        new = not log_path.exists() or self.iteration == 0
        with open(log_path, "w" if new else "a", newline="") as f:
            names = LOG_COLUMNS + tuple(f"rew_{k}" for k in self.env.episode_terms)
            w = csv.DictWriter(f, fieldnames=names, extrasaction="ignore")
            if new:
                w.writeheader()
            end = self.iteration + iterations
            while self.iteration < end:
                row = self.iterate()
                w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
                f.flush()
                if self.log:
                    self._progress(row, end)
                if self.cfg.save_interval > 0 and self.iteration % self.cfg.save_interval == 0:
                    self.save(self.out / f"model_{self.iteration}.pt")
                if time_limit_s is not None and time.perf_counter() - start >= time_limit_s:
                    break
        return self.save(self.out / "model_last.pt")

    def _progress(self, r: dict, end: int) -> None:
        if math.isnan(r["mean_reward"]):  # the mean of no episode yet
            episodes = "no episode ended yet"
        else:
            episodes = f"reward {r['mean_reward']:.3f} | ep len {r['mean_episode_length']:.0f}"
        if self.teacher is not None:
            episodes += f" | distill loss {r['distill_loss']:.4f} | teacher beta {r['teacher_beta']:.2f}"
        print(f"it {r['iteration']}/{end} | {r['iters_per_s']:.2f} it/s | {r['samples_per_s']:.0f} samples/s | "
              f"{episodes} | level {r['terrain_level']:.2f} | "
              f"est loss {r['estimator_vel_loss']:.4f} | arm/waist range {r['action_range']:.2f}", file=sys.stdout, flush=True)

    def checkpoint(self) -> dict:
        ck = make_checkpoint(self.model, self.contract, iteration=self.iteration,
                             optimizer_state=self.ppo.opt.state_dict(),
                             estimator_optimizer_state=self.est.opt.state_dict())
        state = {
            "config": json.dumps(to_dict(self.cfg)),
            "env": _to_torch(self.env.get_state()),
            "obs": {"history": torch.from_numpy(self.obs.history), "heights": torch.from_numpy(self.obs.heights),
                    "critic": torch.from_numpy(self.obs.critic)},
            "torch_rng": torch.get_rng_state(),
            **({"cuda_rng": torch.cuda.get_rng_state(self.device)} if self.device.type == "cuda" else {}),
            "ppo_lr": self.ppo.lr,
            "samples": self.samples, "wall_s": self.wall, "cpu_s": self.cpu,
            "rewards": list(self.rewards), "lengths": list(self.lengths),
        }
        if self.him is not None:
            state["him"] = {"model": self.him.est.state_dict(), "optimizer": self.him.opt.state_dict()}
        if self.teacher is not None:
            state["teacher"] = {**self.teacher_record, "state": _to_torch(self.teacher.get_state()),
                                "distiller": self.distiller.get_state()}
        ck[TRAIN_STATE_KEY] = state
        return ck

    def save(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        torch.save(self.checkpoint(), tmp)
        tmp.replace(path)
        return path

    @classmethod
    def resume(cls, path: str | Path, out_dir: str | Path, *, log: bool = True, overrides: list[str] = (),
               robot: str | None = None) -> "Runner":
        """The run saved at `path`, exactly; `overrides` ('a.b=value', as pimd-train --set) may change its config.
        `robot`, when given, must be the checkpoint's."""
        path = Path(path)
        try:
            with warnings.catch_warnings():  # torch warns about some files it then refuses: the error says it
                warnings.simplefilter("ignore")
                ck = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:
            if torch_archive_kind(path) == "torchscript":
                raise PimdError(f"{path}: an exported TorchScript policy, not a pimd-train checkpoint: resume from a "
                                "run's model_*.pt") from None
            raise PimdError(f"{path}: cannot read the checkpoint ({type(e).__name__}: {str(e).splitlines()[0][:120]})") from None
        if not isinstance(ck, dict) or TRAIN_STATE_KEY not in ck:
            raise PimdError(f"{path}: has no key '{TRAIN_STATE_KEY}': not a pimd-train checkpoint, cannot resume")
        st = ck[TRAIN_STATE_KEY]
        cfg = from_dict(TrainConfig, json.loads(st["config"]), f"{path}: training config")
        if robot is not None and robot != cfg.robot:
            raise PimdError(f"--robot {robot}: {path} is a run of robot '{cfg.robot}'; a resumed run keeps its robot")
        if overrides:
            cfg = with_overrides(cfg, list(overrides))
        r = cls(cfg, out_dir, log=log)
        if r.teacher is not None:
            rec = st["teacher"]
            if r.teacher_record["sha256"] != rec["sha256"]:
                r.close()
                raise PimdError(f"--teacher {cfg.dagger.teacher}: not the file {path} was distilled from (sha256 "
                                f"{r.teacher_record['sha256'][:12]}..., the checkpoint's {rec['sha256'][:12]}...)")
            r.teacher.set_state(_to_numpy(rec["state"]))
            r.distiller.set_state(rec["distiller"])
        r.model.load_state_dict(ck["model_state_dict"])
        r.ppo.opt.load_state_dict(ck["optimizer_state_dict"])
        r.est.opt.load_state_dict(ck["estimator_optimizer_state_dict"])
        r.ppo.lr = float(st["ppo_lr"])
        r.iteration = int(ck["iter"])
        r.samples, r.wall = int(st["samples"]), float(st["wall_s"])
        r.cpu = float(st.get("cpu_s", math.nan))  # not counted by checkpoints older than the column
        r.rewards.extend(st["rewards"])
        r.lengths.extend(st["lengths"])
        r.env.set_state(_to_numpy(st["env"]))
        o = st["obs"]
        r.obs = Obs(o["history"].numpy().copy(), o["heights"].numpy().copy(), o["critic"].numpy().copy())
        if r.him is not None and "him" in st:
            r.him.est.load_state_dict(st["him"]["model"])
            r.him.opt.load_state_dict(st["him"]["optimizer"])
        torch.set_rng_state(st["torch_rng"])
        if r.device.type == "cuda" and "cuda_rng" in st:
            torch.cuda.set_rng_state(st["cuda_rng"], r.device)
        return r

    def close(self) -> None:
        self.env.close()
