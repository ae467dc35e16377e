"""pimd-export: checkpoint -> self-describing ONNX + TorchScript policy, proven equal to the network.

  pimd-export CHECKPOINT [-o OUT] [--robot h1|gr1] [--contract FILE.yaml] [--check N] [--recorded FILE.npz]
  pimd-export --from unitree-rl-gym motion.pt --deploy-config h1.yaml --robot h1 [-o OUT] [--gait-period S]
  pimd-export --from torchscript policy.pt --describe DESCRIPTION.yaml --robot NAME [-o OUT]
  pimd-export --from mjlab policy.onnx --robot NAME [-o OUT]   (writes OUT.onnx only)
  pimd-export --inspect CHECKPOINT_OR_ARTIFACT
  pimd-export --stand --robot h1|gr1 [-o OUT]
Exit 0 on success, 2 on bad input or a failed parity check (one line on stderr)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pimd.argparse_oneline import OneLineParser
from pimd.errors import PimdError

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
MAX_CHECKS = 10_000
FOREIGN = ("unitree-rl-gym", "torchscript", "mjlab")


def _parser() -> OneLineParser:
    p = OneLineParser(prog="pimd-export", description=__doc__.splitlines()[0],
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", help="pimd or HIMLoco checkpoint (.pt), or a TorchScript policy")
    p.add_argument("-o", "--out", help="output stem: writes OUT.onnx, OUT.pt, OUT.parity.json "
                                       "(default: CHECKPOINT_policy beside the input; an existing folder: "
                                       "that name inside it)")
    p.add_argument("--robot", help="robot config (h1, gr1 or a YAML path): contract defaults and checks")
    p.add_argument("--contract", help="contract YAML (all fields, or with --robot the ones that differ)")
    p.add_argument("--check", type=int, default=8, metavar="N", help="random observation batches for parity (default 8)")
    p.add_argument("--recorded", help=".npz with obs_history [N, H*one_step] (and heights) to compare on as well")
    p.add_argument("--seed", type=int, default=0, help="seed of the random parity batches")
    p.add_argument("--from", dest="source", choices=FOREIGN, help="import another trainer's policy: "
                   "unitree-rl-gym (with --deploy-config), torchscript (with --describe), or mjlab's ONNX (its "
                   "metadata says the rest)")
    p.add_argument("--deploy-config", help="unitree_rl_gym deploy yaml (deploy_real or deploy_mujoco form)")
    p.add_argument("--describe", help="policy description YAML for a TorchScript module (docs/policies.md)")
    p.add_argument("--gait-period", type=float, metavar="S", help="gait clock period, seconds (unitree-rl-gym: 0.8)")
    p.add_argument("--inspect", metavar="PATH", help="print format, sizes and contract of a checkpoint or artifact")
    p.add_argument("--stand", action="store_true", help="write the stand-only policy (zero actions) for --robot")
    return p


def out_stem(out: str | None, default: Path) -> Path:
    """-o OUT as the artifacts' stem, checked writable before any work; a folder takes `default`'s name."""
    from pimd.export.artifact import artifact_paths
    from pimd.output_paths import output_file

    stem = Path(out) if out is not None else default
    if stem.is_dir():
        stem = stem / default.name
    output_file(artifact_paths(stem)[0], "-o")
    return stem


def run(args: argparse.Namespace) -> None:
    from pimd.export.describe import describe
    from pimd.export.pipeline import default_out, export_policy, export_stand

    if not 1 <= args.check <= MAX_CHECKS:  # the batches are built in memory before the first is run
        raise PimdError(f"--check {args.check}: needs 1 to {MAX_CHECKS} batches")
    if not 0 <= args.seed < 2**63:
        raise PimdError(f"--seed {args.seed}: needs an integer from 0 to 2**63 - 1")
    unused = (("-o", args.out), ("--robot", args.robot)) if args.inspect else ()
    for flag, value in unused + ((("--contract", args.contract), ("--recorded", args.recorded))
                                 if args.inspect or args.stand else ()):
        if value is not None:  # it would be quietly ignored: the user meant something else
            raise PimdError(f"{flag} {value}: means nothing with {'--inspect' if args.inspect else '--stand'}")
    _check_import_flags(args)
    if args.inspect:
        print(describe(args.inspect))
    elif args.stand:
        if args.robot is None:
            raise PimdError("--stand needs --robot h1|gr1")
        r = export_stand(args.robot, out_stem(args.out, Path(f"{args.robot}_stand")), checks=args.check, seed=args.seed)
        print(f"wrote {r.onnx_path} {r.pt_path} {r.report_path}")
    elif args.source == "mjlab":
        from pimd.export.mjlab import export_mjlab

        m = export_mjlab(args.checkpoint, out_stem(args.out, default_out(Path(args.checkpoint))), robot=args.robot,
                         checks=args.check, seed=args.seed, recorded=args.recorded)
        print(f"wrote {m.onnx_path} {m.report_path} (ONNX only: pimd makes no TorchScript module from an ONNX graph)")
    elif args.source is not None:
        from pimd.export.pipeline import export_foreign

        r = export_foreign(args.checkpoint, out_stem(args.out, default_out(Path(args.checkpoint))), robot=args.robot,
                           source=args.source, deploy_config=args.deploy_config, description=args.describe,
                           gait_period=args.gait_period, checks=args.check, seed=args.seed, recorded=args.recorded)
        print(f"wrote {r.onnx_path} {r.pt_path} {r.report_path}")
    else:
        r = export_policy(args.checkpoint, out_stem(args.out, default_out(Path(args.checkpoint))), robot=args.robot,
                          contract_file=args.contract,
                          checks=args.check, seed=args.seed, recorded=args.recorded)
        print(f"wrote {r.onnx_path} {r.pt_path} {r.report_path}")


def _check_import_flags(args: argparse.Namespace) -> None:
    """--from's companions go with it, and each with its own source."""
    needs = {"unitree-rl-gym": ("--deploy-config", args.deploy_config), "torchscript": ("--describe", args.describe)}
    if args.source is None:
        for flag, value in (("--deploy-config", args.deploy_config), ("--describe", args.describe),
                            ("--gait-period", args.gait_period)):
            if value is not None:
                raise PimdError(f"{flag} {value}: means nothing without --from")
        return
    if args.inspect or args.stand:
        raise PimdError(f"--from {args.source}: means nothing with {'--inspect' if args.inspect else '--stand'}")
    if args.robot is None:
        raise PimdError(f"--from {args.source} needs --robot (the robot the policy drives)")
    if args.source == "mjlab":
        for flag, value in (*needs.values(), ("--contract", args.contract), ("--gait-period", args.gait_period)):
            if value is not None:
                raise PimdError(f"{flag} {value}: means nothing with --from mjlab (the ONNX file's metadata says how "
                                "the policy was trained)")
        return
    if args.contract is not None:
        raise PimdError(f"--contract {args.contract}: means nothing with --from (the {needs[args.source][0]} file "
                        "says how the policy was trained)")
    flag, value = needs[args.source]
    if value is None:
        raise PimdError(f"--from {args.source} needs {flag} FILE")
    for other, v in needs.values():
        if other != flag and v is not None:
            raise PimdError(f"{other} {v}: means nothing with --from {args.source} (it takes {flag})")
    if args.gait_period is not None and not 0 < args.gait_period < 1e3:
        raise PimdError(f"--gait-period {args.gait_period}: needs a period in seconds above 0")


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if sum((args.checkpoint is not None, args.inspect is not None, args.stand)) != 1:
        parser.error("give exactly one of CHECKPOINT, --inspect PATH, --stand")
    before: dict[Path, tuple[int, int] | None] = {}
    try:
        before = _artifact_stats(args)
        run(args)
    except PimdError as e:
        print(f"pimd-export: {' '.join(str(e).split())}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # artifacts written but not (yet) proven equal must not be deployed
        removed = [p for p, st in before.items() if p.exists() and _stat(p) != st]
        for p in removed:
            p.unlink()
        print(f"pimd-export: interrupted{'; removed ' + ' '.join(map(str, removed)) if removed else ''}", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def _stat(p: Path) -> tuple[int, int] | None:
    try:
        st = p.stat()
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns


def _artifact_stats(args: argparse.Namespace) -> dict[Path, tuple[int, int] | None]:
    """The files this run may write, as they are before it: what changed is this run's."""
    from pimd.export.artifact import artifact_paths
    from pimd.export.pipeline import default_out

    if args.inspect:
        return {}
    try:
        stem = out_stem(args.out, Path(f"{args.robot}_stand") if args.stand else default_out(Path(args.checkpoint)))
    except PimdError:
        return {}  # run() says why
    paths = artifact_paths(stem)
    return {p: _stat(p) for p in (*paths, paths[0].with_suffix(".parity.json"))}


if __name__ == "__main__":
    sys.exit(main())
