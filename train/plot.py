"""Training curves from pimd-train log.csv files as a PNG (needs matplotlib, an optional extra);
several logs are drawn over each other, against iterations, wall time, CPU time or samples.

    python -m pimd.train.plot RUN/log.csv [RUN2/log.csv ...] [--x iteration|wall_s|cpu_s|samples] [-o RUN/curves.png]"""
from __future__ import annotations

import csv
import io
import math
import sys
from pathlib import Path

from pimd.argparse_oneline import OneLineParser
from pimd.errors import PimdError
from pimd.input_files import read_text

X_AXES = {"iteration": "iteration", "wall_s": "wall time (s)", "cpu_s": "CPU time (s, all threads)", "samples": "samples"}
PANELS = (("mean_reward", "mean episode reward"), ("mean_episode_length", "mean episode length (steps)"),
          ("estimator_vel_loss", "estimator velocity loss"), ("terrain_level", "terrain level"))


def read_log(path: Path) -> dict[str, list[float]]:
    rows = list(csv.DictReader(io.StringIO(read_text(path, "log", PimdError), newline="")))
    if not rows or "iteration" not in rows[0]:
        raise PimdError(f"{path}: not a pimd-train log (no 'iteration' column)")
    return {k: [float(r[k]) if r[k] not in ("", None) else math.nan for r in rows] for k in rows[0]}


def plot(logs: list[Path], out: Path, x: str = "iteration") -> Path:
    runs = [(log, read_log(log)) for log in logs]
    for log, data in runs:
        if x not in data:
            raise PimdError(f"{log}: no '{x}' column to plot against")
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PimdError("plotting needs matplotlib (pip install matplotlib)") from None
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5))
    for ax, (key, title) in zip(axes.ravel(), PANELS):
        for log, data in runs:
            ax.plot(data[x], data[key], lw=1.2, label=log.parent.name or str(log))
        ax.set_title(title)
        ax.set_xlabel(X_AXES[x])
        ax.grid(alpha=0.3)
    if len(runs) > 1:
        axes[0, 0].legend()
    fig.suptitle(f"pimd-train: {logs[0]}" if len(logs) == 1 else f"pimd-train: {len(logs)} runs")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return out


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(prog="python -m pimd.train.plot", description=__doc__.splitlines()[0])
    p.add_argument("logs", nargs="+", metavar="log")
    p.add_argument("--x", choices=tuple(X_AXES), default="iteration", help="horizontal axis (default iteration)")
    p.add_argument("-o", "--out", help="PNG to write (default: curves.png beside the first log)")
    a = p.parse_args(argv)
    logs = [Path(log) for log in a.logs]
    try:
        print(f"wrote {plot(logs, Path(a.out) if a.out else logs[0].with_name('curves.png'), a.x)}")
    except PimdError as e:
        print(f"pimd-train plot: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
