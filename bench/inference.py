"""Policy inference latency on one CPU thread: ONNX Runtime vs TorchScript vs eager PyTorch
(the baseline), for the H1 and GR-1 PIM-size networks, batch 1 as the daemon runs them, and for a
recurrent policy of unitree_rl_gym's form (LSTM 64 + MLP 32, state carried between calls).

    python bench/inference.py [--iterations N] [--json]

Each iteration calls every backend once, in rotating order, so drift on a shared machine hits all
three alike. Times include numpy -> tensor -> numpy. With --json the last line is one JSON object;
its top-level *_p99_us are the worst over the PIM robots, per-robot figures are under "robots", the
recurrent policy's under "recurrent" (onnx: pimd's runtime feeding h/c in and out; torchscript:
the module keeping its state; eager: the original stateful module)."""
from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pimd.argparse_oneline import OneLineParser
from pimd.contract import PolicyContract
from pimd.export.artifact import write_artifacts
from pimd.export.networks import PimActorCritic, PimDims, deployable
from pimd.export.parity import random_batches
from pimd.robot_config import load_robot_config

BACKENDS = ("onnx", "torchscript", "eager")
CRITIC_OBS = 300  # not part of the deployed network


def backends(robot: str, tmp: Path) -> tuple[dict, dict[str, np.ndarray], PolicyContract]:
    import onnxruntime as ort

    contract = PolicyContract.for_robot(load_robot_config(robot), "pim")
    torch.manual_seed(0)
    dims = PimDims(one_step=contract.one_step_dim, history_length=contract.history_length,
                   n_actions=contract.n_actions, critic_obs=CRITIC_OBS, n_heights=contract.n_heights)
    eager = deployable(PimActorCritic(dims, contract.history_order))
    onnx_path, pt_path = write_artifacts(eager, contract, tmp / robot)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    session = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
    scripted = torch.jit.load(str(pt_path))
    feed = random_batches(contract, 1, seed=1)[0]

    def torch_call(module):
        def call():
            with torch.inference_mode():
                return module(*(torch.from_numpy(feed[n]) for n in contract.input_names)).numpy()
        return call

    calls = {"onnx": lambda: session.run(None, feed)[0], "torchscript": torch_call(scripted), "eager": torch_call(eager)}
    return calls, feed, contract


def recurrent_backends(tmp: Path) -> tuple[dict, np.ndarray]:
    """pimd-export --from unitree-rl-gym on a module of that form, then pimd's own runtime."""
    import contextlib
    import io

    import sys

    from pimd.export.pipeline import export_foreign
    from pimd.runtime import load_policy

    sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
    from foreign_policies import DEPLOY_MUJOCO, UnitreeFormLSTM, scripted  # the tests' synthetic form

    original = torch.jit.load(str(scripted(UnitreeFormLSTM(), tmp / "motion.pt")))
    (tmp / "deploy.yaml").write_text(DEPLOY_MUJOCO)
    with contextlib.redirect_stdout(io.StringIO()):  # the parity report
        export_foreign(tmp / "motion.pt", tmp / "recurrent", robot="h1", source="unitree-rl-gym",
                       deploy_config=tmp / "deploy.yaml", checks=1)
    onnx, ts = load_policy(tmp / "recurrent.onnx"), load_policy(tmp / "recurrent.pt")
    obs = np.random.default_rng(1).uniform(-1, 1, 41).astype(np.float32)

    def eager():
        with torch.inference_mode():
            return original(torch.from_numpy(obs.reshape(1, -1)))[0].numpy()
    return {"onnx": lambda: onnx.act(obs), "torchscript": lambda: ts.act(obs), "eager": eager}, obs


def measure(calls: dict, iterations: int, warmup: int) -> dict[str, dict[str, float]]:
    for _ in range(warmup):
        for f in calls.values():
            f()
    samples = {k: np.empty(iterations) for k in calls}
    names = list(calls)
    clock = time.perf_counter_ns
    for i in range(iterations):
        for k in names[i % len(names):] + names[:i % len(names)]:
            t0 = clock()
            calls[k]()
            samples[k][i] = clock() - t0
    return {k: {"p50_us": float(np.percentile(v, 50) / 1e3), "p99_us": float(np.percentile(v, 99) / 1e3)}
            for k, v in samples.items()}


def main() -> None:
    ap = OneLineParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=2000, help="timed calls per backend and robot (default 2000)")
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for robot in ("h1", "gr1"):
            calls, feed, contract = backends(robot, Path(tmp))
            outs = {k: f() for k, f in calls.items()}
            spread = max(float(np.abs(outs[k] - outs["eager"]).max()) for k in outs)
            r = measure(calls, args.iterations, args.warmup)
            results[robot] = r
            base = r["eager"]["p50_us"]
            print(f"{robot}: PIM network, inputs obs_history {feed['obs_history'].shape[1]} + heights "
                  f"{feed['heights'].shape[1]} -> {contract.n_actions} actions, {args.iterations} calls each, "
                  f"1 thread (max |diff| between backends {spread:.2g})")
            for k in BACKENDS:
                print(f"  {k:<12} p50 {r[k]['p50_us']:8.1f} us   p99 {r[k]['p99_us']:8.1f} us   "
                      f"p50 vs eager baseline {r[k]['p50_us'] / base:5.2f}x")
        calls, obs = recurrent_backends(Path(tmp))
        recurrent = measure(calls, args.iterations, args.warmup)
        base = recurrent["eager"]["p50_us"]
        print(f"recurrent (unitree_rl_gym form): obs {obs.shape[0]} -> LSTM 64 -> 32 -> 10 actions, state carried, "
              f"{args.iterations} calls each, 1 thread")
        for k in BACKENDS:
            print(f"  {k:<12} p50 {recurrent[k]['p50_us']:8.1f} us   p99 {recurrent[k]['p99_us']:8.1f} us   "
                  f"p50 vs eager baseline {recurrent[k]['p50_us'] / base:5.2f}x")
    if args.json:
        top = {f"{k}_p99_us": max(results[r][k]["p99_us"] for r in results) for k in BACKENDS}
        top |= {f"{k}_p50_us": max(results[r][k]["p50_us"] for r in results) for k in BACKENDS}
        print(json.dumps({**top, "iterations": args.iterations, "threads": 1, "robots": results,
                          "recurrent": recurrent}))


if __name__ == "__main__":
    main()
