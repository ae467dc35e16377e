"""pimd-train: train a PIM policy for H1 or GR-1 on MuJoCo; writes OUT/log.csv and checkpoints
OUT/model_<it>.pt, OUT/model_last.pt that pimd-export reads.

  pimd-train --robot h1|gr1 [--iterations N] [--num-envs N] [--out DIR] [--resume CKPT]
             [--terrain flat|curriculum] [--gains policy|stand] [--seed S] [--threads N] [--shadow-him]
             [--time-limit MIN] [--set SECTION.FIELD=VALUE ...]
             [--teacher POLICY.onnx [--teacher-beta0 B] [--teacher-decay N]]
`--teacher` distils an exported policy into the PIM student (DAgger) instead of PPO.
`--set` overrides any field of the training config (pimd/train/config.py), e.g.
`--set ppo.init_std=0.2 --set env.randomization.push_force=100`; values are read as YAML scalars.
Exit 0 on success, 2 on bad input (one line on stderr)."""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys

from pimd.argparse_oneline import OneLineParser
from pimd.errors import PimdError

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def _parser() -> OneLineParser:
    p = OneLineParser(prog="pimd-train", description=__doc__.splitlines()[0],
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", choices=("h1", "gr1"), help="robot to train (not needed with --resume)")
    p.add_argument("--variant", help="robot variant (GR-1: T1 or T2)")
    p.add_argument("--iterations", type=int, default=1500, help="PPO iterations to run (default 1500; with --resume: more)")
    p.add_argument("--num-envs", type=int, default=64, help="parallel environments (default 64)")
    p.add_argument("--out", default="runs/pim", help="output folder (default runs/pim)")
    p.add_argument("--resume", metavar="CKPT", help="continue a run exactly from its checkpoint")
    p.add_argument("--terrain", choices=("flat", "curriculum"), default="flat", help="terrain (default flat)")
    p.add_argument("--gains", choices=("policy", "stand"), default="policy",
                   help="PD gains trained with and written into the contract: the config's policy gains "
                        "(default) or its stiffer stand gains")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="physics threads and torch threads (default 2)")
    p.add_argument("--time-limit", type=float, metavar="MIN", help="stop (and save) after this many minutes")
    p.add_argument("--save-interval", type=int, default=100,
                   help="iterations between checkpoints (default 100; 0: model_last.pt only)")
    p.add_argument("--shadow-him", action="store_true",
                   help="also train a blind HIM estimator on the same data (for bench/estimator_compare.py)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a training-config field (repeatable), e.g. ppo.init_std=0.2")
    p.add_argument("--teacher", metavar="POLICY.onnx",
                   help="distil this exported policy (DAgger) instead of PPO: it acts with probability beta early on, "
                        "the student's action mean learns its action on every state visited")
    p.add_argument("--teacher-beta0", type=float, default=1.0,
                   help="the teacher's share of the acting at the start (default 1)")
    p.add_argument("--teacher-decay", type=int, default=50,
                   help="iterations over which that share falls linearly to 0 (default 50)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def run(args: argparse.Namespace) -> None:
    from pimd.train.config import (MAX_ENVS, PLACEMENT, DaggerConfig, EnvConfig, EstimatorConfig, TrainConfig,
                                   with_overrides)
    from pimd.output_paths import output_folder
    from pimd.train.runner import Runner

    if args.iterations < 1:
        raise PimdError(f"--iterations {args.iterations}: needs at least 1")
    if not 0 <= args.seed < 2**63:  # numpy and torch take no other seeds
        raise PimdError(f"--seed {args.seed}: needs an integer from 0 to 2**63 - 1")
    cpus = len(os.sched_getaffinity(0))
    if args.threads > 4 * cpus:  # 100000 hung the physics pool; past the CPUs a thread only waits for one
        raise PimdError(f"--threads {args.threads}: more than 4 per CPU (this process may use {cpus})")
    if args.time_limit is not None and not 0 < args.time_limit < math.inf:  # NaN fails too
        raise PimdError(f"--time-limit {args.time_limit}: needs a finite number of minutes > 0")
    defaults = _parser().parse_args([])
    if args.resume:
        for flag in ("num_envs", "terrain", "gains", "seed", "save_interval", "shadow_him", "variant", "teacher",
                     "teacher_beta0", "teacher_decay"):
            if getattr(args, flag) != getattr(defaults, flag):  # it was quietly ignored
                raise PimdError(f"--{flag.replace('_', '-')} {getattr(args, flag)} with --resume: a resumed run keeps its "
                                "checkpoint's config")
        if args.threads != defaults.threads:  # where it runs may change: as the --set it stands for
            args.set = [f"torch_threads={args.threads}", f"env.nthread={args.threads}", *args.set]
        for item in args.set:
            if item.partition("=")[0] not in PLACEMENT:
                raise PimdError(f"--set {item!r} with --resume: a resumed run keeps its checkpoint's config; only "
                                f"where it runs may change ({', '.join(PLACEMENT)})")
        runner = Runner.resume(args.resume, output_folder(args.out, "--out"), log=not args.quiet, overrides=args.set,
                               robot=args.robot)
    else:
        if args.robot is None:
            raise PimdError("--robot h1|gr1 is required (or --resume CKPT)")
        if args.num_envs < 4:
            raise PimdError(f"--num-envs {args.num_envs}: needs at least 4 (PPO splits the batch into 4 minibatches)")
        if args.num_envs > MAX_ENVS:  # 10**11 spent minutes copying models, then crashed
            raise PimdError(f"--num-envs {args.num_envs}: at most {MAX_ENVS}")
        if args.threads < 1:
            raise PimdError(f"--threads {args.threads}: needs at least 1")
        if args.save_interval < 0:
            raise PimdError(f"--save-interval {args.save_interval}: needs 0 (a checkpoint at the end only) or more")
        if args.teacher is None and (args.teacher_beta0, args.teacher_decay) != (defaults.teacher_beta0,
                                                                     defaults.teacher_decay):
            raise PimdError("--teacher-beta0/--teacher-decay need --teacher")
        if not 0.0 <= args.teacher_beta0 <= 1.0:  # NaN fails too
            raise PimdError(f"--teacher-beta0 {args.teacher_beta0}: needs a probability from 0 to 1")
        if args.teacher_decay < 1:
            raise PimdError(f"--teacher-decay {args.teacher_decay}: needs at least 1 iteration")
        if args.teacher is not None and args.gains != "policy":
            raise PimdError(f"--gains {args.gains} with --teacher: the student takes the teacher's gains")
        cfg = TrainConfig(robot=args.robot, variant=args.variant, gains=args.gains, iterations=args.iterations, seed=args.seed,
                          save_interval=args.save_interval, torch_threads=args.threads,
                          estimator=dataclasses.replace(EstimatorConfig(), shadow_him=args.shadow_him),
                          # absolute: a resumed run (from any folder) reloads it and checks its hash
                          dagger=DaggerConfig(teacher=None if args.teacher is None else os.path.abspath(args.teacher),
                                              beta0=args.teacher_beta0,
                                              decay_iters=args.teacher_decay),
                          env=dataclasses.replace(EnvConfig(), num_envs=args.num_envs, terrain=args.terrain,
                                                  nthread=args.threads))
        runner = Runner(with_overrides(cfg, args.set), output_folder(args.out, "--out"), log=not args.quiet)
    try:
        path = runner.learn(args.iterations, None if args.time_limit is None else args.time_limit * 60)
    finally:
        runner.close()
    print(f"wrote {path} (iteration {runner.iteration}, log {runner.out / 'log.csv'})")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        run(args)
    except PimdError as e:
        print(f"pimd-train: {' '.join(str(e).split())}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # the checkpoints saved so far stay; --resume continues from one
        print(f"pimd-train: interrupted (checkpoints so far in {args.out})", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


if __name__ == "__main__":
    sys.exit(main())
