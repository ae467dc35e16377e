"""Training samples/s (collection + PPO + estimator updates) next to bare batched MuJoCo stepping
of the same model, the same batch and the same states, measured in the same run.

bare: the physics backend alone replaying the timed iterations' physics: every control period
is stepped again from the state it started from, with the targets and pushes it had (one
rollout call per period, the same per-env models), so the bare run does exactly the physics work
of the training run and nothing else. Each iteration is replayed right after it ran, so both see
the same load on a shared machine. ratio = train / bare; collect_ratio leaves the learning out
(physics + observations + rewards + policy inference).

ratio_bound: the ratio if collecting cost nothing but the bare physics and every floating-point
operation of the learning (counted on the last iteration's batch) ran at the training device's
matmul rate in the run's precision (`sgemm_gflops`, measured here on the PPO minibatch's largest layer,
in bfloat16 with `--set matmul_precision=bf16`: `precision`, train/precision.py): no implementation
of the same method, networks and batch that does the same arithmetic on this machine can exceed it.
It is only as good as that rate: on a small batch or a loaded machine the measured rate is low and the
bound comes out below the ratio actually reached (8 envs on a loaded 2-core machine: ratio 0.024,
bound 0.017); read it at the default batch.

    python bench/train_throughput.py [--robot gr1] [--num-envs 128] [--iterations 3] [--terrain flat]
                                     [--set SECTION.FIELD=VALUE ...] [--json]
`--set` changes the training config as pimd-train's does, e.g. `--set ppo.epochs=2 --set estimator.epochs=2`,
or `--set env.physics=warp` for MuJoCo Warp (on a GPU; `--set env.warp_device=cpu` runs it, slowly, on
the CPU, where the ratios mean nothing: the replay, each period's state set and then stepped, ran at half
the rate of collection's own steps, collect_ratio 2.0 at 8 envs); `--set device=cuda` runs the networks on a GPU.
"""
from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from pimd.argparse_oneline import OneLineParser
from pimd.errors import PimdError
from pimd.train.config import EnvConfig, TrainConfig, with_overrides
from pimd.train.runner import Runner


class Recorder:
    """Wraps the backend's step to keep (state before, targets, pushes) of every period."""

    def __init__(self, backend):
        self.backend, self.periods, self.on = backend, [], False
        self._step = backend.step
        backend.step = self.step

    def step(self, ctrl, xfrc):
        if self.on:
            self.periods.append((self.backend.get_state(), ctrl.copy(), xfrc.copy()))
        self._step(ctrl, xfrc)

    def replay(self) -> float:
        """env-steps/s of the backend alone over the recorded periods."""
        b, saved, dt = self.backend, self.backend.get_state(), 0.0
        for state, ctrl, xfrc in self.periods:
            b.set_state(state)
            t0 = time.perf_counter()
            self._step(ctrl, xfrc)
            dt += time.perf_counter() - t0
        b.set_state(saved)
        return b.num_envs * len(self.periods) / dt


def learn_flops(r: Runner) -> int:
    """Floating-point operations of one PPO + estimator update on the runner's current batch."""
    s = r.storage
    with FlopCounterMode(display=False) as fc:
        r.ppo.update(s)
        r.est.update(s.flat("history"), s.flat("heights"), s.flat("next_vel"), s.flat("next_target"))
    return fc.get_total_flops()


def matmul_gflops(rows: int, k: int, n: int, device: torch.device, dtype: torch.dtype, seconds: float = 0.5) -> float:
    """Best matmul rate over repeated (rows, k) @ (k, n) products on the training device in the training's
    precision (CPU: the torch threads as set)."""
    a, b = torch.randn(rows, k, device=device).to(dtype), torch.randn(k, n, device=device).to(dtype)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    best, end = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < end:
        sync()
        t0 = time.perf_counter()
        a @ b
        sync()
        best = max(best, 2 * rows * k * n / (time.perf_counter() - t0) / 1e9)
    return best


def main() -> None:
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="gr1", choices=("h1", "gr1"))
    p.add_argument("--num-envs", type=int, default=128)
    p.add_argument("--iterations", type=int, default=3, help="timed iterations (after one warm-up)")
    p.add_argument("--terrain", default="flat", choices=("flat", "curriculum"))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a training-config field (repeatable), as pimd-train --set")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    for flag, value, least in (("--num-envs", a.num_envs, 4), ("--iterations", a.iterations, 1),
                               ("--threads", a.threads, 1)):
        if value < least:
            p.error(f"{flag} {value}: needs at least {least}")
    with tempfile.TemporaryDirectory() as tmp:
        try:
            cfg = with_overrides(TrainConfig(robot=a.robot, save_interval=0, torch_threads=a.threads,
                                             env=dataclasses.replace(EnvConfig(), num_envs=a.num_envs, terrain=a.terrain,
                                                                     nthread=a.threads)), a.set)
            r = Runner(cfg, tmp, log=False)  # a device or physics backend this machine lacks is refused here
        except PimdError as e:
            print(f"train_throughput: {e}", file=sys.stderr)
            sys.exit(2)
        r.iterate()  # warm-up: first allocations, robots off their spawn
        steps = cfg.ppo.steps_per_env * a.iterations
        rec = Recorder(r.env.backend)
        collect = learn = bare_s = 0.0
        for _ in range(a.iterations):  # each iteration's physics replayed right after it: the same machine load
            rec.periods, rec.on = [], True
            row = r.iterate()
            rec.on = False
            collect += row["collect_s"]
            learn += row["learn_s"]
            bare_s += a.num_envs * len(rec.periods) / rec.replay()
        flop_per_sample = learn_flops(r) / r.storage.rewards.numel()
        hidden = r.dims.actor_hidden
        gemm = matmul_gflops(2 * r.storage.rewards.numel() // cfg.ppo.minibatches, hidden[0], hidden[1], r.device,
                            torch.bfloat16 if cfg.matmul_precision == "bf16" else torch.float32)
        r.close()
    samples = a.num_envs * steps
    physics = cfg.env.physics if cfg.env.physics == "mujoco" else f"{cfg.env.physics}:{cfg.env.warp_device}"
    bare_rate = samples / bare_s
    res = {
        "robot": a.robot, "terrain": a.terrain, "num_envs": a.num_envs, "threads": a.threads, "samples": samples,
        "physics": physics, "device": cfg.device, "precision": cfg.matmul_precision,
        "ppo_epochs": cfg.ppo.epochs, "estimator_epochs": cfg.estimator.epochs,
        "train_samples_per_s": round(samples / (collect + learn), 1),
        "collect_samples_per_s": round(samples / collect, 1),
        "bare_steps_per_s": round(bare_rate, 1),
        "ratio": round(samples / (collect + learn) / bare_rate, 3),
        "collect_ratio": round(samples / collect / bare_rate, 3),
        "learn_share": round(learn / (collect + learn), 3),
        "learn_gflop_per_sample": round(flop_per_sample / 1e9, 5),
        "sgemm_gflops": round(gemm, 1),
        "ratio_bound": round(1.0 / (1.0 + bare_rate * flop_per_sample / (gemm * 1e9)), 3),
    }
    print(f"{a.robot} {a.terrain}, {a.num_envs} envs, {a.threads} threads, {samples} samples timed, "
          f"hidden layers in {cfg.matmul_precision}")
    print(f"  bare physics         : {bare_rate:9.0f} env-steps/s ({physics}, the same periods replayed)")
    print(f"  collection only      : {res['collect_samples_per_s']:9.0f} samples/s  ratio {res['collect_ratio']:.2f}")
    print(f"  training (all)       : {res['train_samples_per_s']:9.0f} samples/s  ratio {res['ratio']:.2f} "
          f"(learning {100 * res['learn_share']:.0f} % of the time)")
    print(f"  bound                : ratio {res['ratio_bound']:.2f} with the physics alone and the learning's "
          f"{flop_per_sample / 1e6:.1f} MFLOP/sample at {gemm:.0f} GFLOP/s (the {r.device.type}'s {cfg.matmul_precision} matmul rate)")
    if a.json:
        print(json.dumps(res))


if __name__ == "__main__":
    main()
