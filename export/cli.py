"""pimd-export: checkpoint -> self-describing ONNX + TorchScript policy, proven equal to the network.

  pimd-export CHECKPOINT [-o OUT] [--robot h1|gr1] [--contract FILE.yaml] [--check N] [--recorded FILE.npz]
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

    if args.check < 1:
        raise PimdError(f"--check {args.check}: needs at least 1 batch")
    if args.inspect:
        print(describe(args.inspect))
    elif args.stand:
        if args.robot is None:
            raise PimdError("--stand needs --robot h1|gr1")
        r = export_stand(args.robot, out_stem(args.out, Path(f"{args.robot}_stand")), checks=args.check, seed=args.seed)
        print(f"wrote {r.onnx_path} {r.pt_path} {r.report_path}")
    else:
        r = export_policy(args.checkpoint, out_stem(args.out, default_out(Path(args.checkpoint))), robot=args.robot,
                          contract_file=args.contract,
                          checks=args.check, seed=args.seed, recorded=args.recorded)
        print(f"wrote {r.onnx_path} {r.pt_path} {r.report_path}")


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if sum((args.checkpoint is not None, args.inspect is not None, args.stand)) != 1:
        parser.error("give exactly one of CHECKPOINT, --inspect PATH, --stand")
    try:
        run(args)
    except PimdError as e:
        print(f"pimd-export: {' '.join(str(e).split())}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == "__main__":
    sys.exit(main())
