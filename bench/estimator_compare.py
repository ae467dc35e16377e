"""PIM vs HIM: velocity-estimate error with heights (PIM) and without (HIM) on the same
rough-terrain batch after the same number of iterations.

Design: one training run on the terrain curriculum trains the policy with its PIM estimator
(history + heights) and, beside it, a blind HIM estimator (history only, same sizes otherwise,
same loss, optimiser, mirrored data and minibatches) on exactly the same collected trajectories;
the HIM estimator never drives the policy. After the run, a fresh batch of envs spread over
every terrain level is driven by the trained policy (mean actions, fixed seed) and both
estimators are scored on the same samples: RMS error of the estimated base velocity against the
simulator's next-step velocity, overall and per terrain kind.

    python bench/estimator_compare.py [--robot h1] [--iterations 30] [--num-envs 64] [--gains policy|stand] [--json]
    python bench/estimator_compare.py --checkpoint RUN/model_last.pt   # a run made with pimd-train --shadow-him
"""
from __future__ import annotations

import dataclasses
import json
import tempfile

import numpy as np
import torch

from pimd.argparse_oneline import OneLineParser
from pimd.train.config import EnvConfig, EstimatorConfig, TrainConfig
from pimd.train.env import TrainEnv
from pimd.train.runner import Runner


def evaluate(r: Runner, num_envs: int, steps: int, seed: int) -> dict:
    cfg = dataclasses.replace(r.cfg.env, num_envs=num_envs, init_level_max=r.cfg.env.terrain_levels - 1)
    env = TrainEnv(r.world, cfg, seed=seed)
    env.action_range = 1.0
    obs = env.reset_all()
    hist, hts, vel, kind = [], [], [], []
    for _ in range(steps):
        h, he = torch.from_numpy(obs.history), torch.from_numpy(obs.heights)
        with torch.no_grad():
            a = r.model.act_inference(h.to(r.device), he.to(r.device))
        kind.append(env.kind.copy())
        st = env.step(a.cpu().numpy().astype(np.float64))
        hist.append(h)
        hts.append(he)
        vel.append(torch.from_numpy(st.next_vel.astype(np.float32)))
        obs = st.obs
    env.close()
    H, He, V, K = torch.cat(hist), torch.cat(hts), torch.cat(vel), np.concatenate(kind)
    out = {"samples": len(V), "pim_rms": r.est.velocity_error(H, He, V), "him_rms": r.him.velocity_error(H, He, V),
           "per_kind": {}}
    for k, name in enumerate(r.world.terrain.kinds):
        m = torch.from_numpy(K == k)
        if m.any():
            out["per_kind"][name] = {"pim_rms": r.est.velocity_error(H[m], He[m], V[m]),
                                     "him_rms": r.him.velocity_error(H[m], He[m], V[m])}
    return out


def main() -> None:
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="h1", choices=("h1", "gr1"))
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--eval-envs", type=int, default=70)
    p.add_argument("--eval-steps", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--gains", choices=("policy", "stand"), default="policy",
                   help="PD gains trained with (stand: the robots stay up long enough to cross the terrain)")
    p.add_argument("--checkpoint", help="evaluate this pimd-train --shadow-him checkpoint instead of training")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if a.checkpoint:
            r = Runner.resume(a.checkpoint, tmp, log=False)
            if r.him is None:
                raise SystemExit(f"{a.checkpoint}: trained without --shadow-him: no HIM estimator to compare")
        else:
            cfg = TrainConfig(robot=a.robot, seed=a.seed, save_interval=0, gains=a.gains,
                              env=dataclasses.replace(EnvConfig(), num_envs=a.num_envs, terrain="curriculum"),
                              estimator=dataclasses.replace(EstimatorConfig(), shadow_him=True))
            r = Runner(cfg, tmp, log=True)
            for _ in range(a.iterations):
                r._progress(r.iterate(), a.iterations)
        res = evaluate(r, a.eval_envs, a.eval_steps, seed=12345)
        res.update(robot=r.cfg.robot, iterations=r.iteration)
        r.close()
    print(f"{res['robot']} after {res['iterations']} iterations, {res['samples']} rough-terrain samples:")
    print(f"  velocity RMS error  PIM (history + heights) {res['pim_rms']:.4f} m/s   HIM (history) {res['him_rms']:.4f} m/s")
    for k, v in res["per_kind"].items():
        print(f"    {k:12s} PIM {v['pim_rms']:.4f}   HIM {v['him_rms']:.4f}")
    if a.json:
        print(json.dumps(res))


if __name__ == "__main__":
    main()
