"""Training curves from a pimd-train log.csv as a PNG (needs matplotlib, an optional extra).

    python -m pimd.train.plot RUN/log.csv [-o RUN/curves.png]"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

from pimd.errors import PimdError

PANELS = (("mean_reward", "mean episode reward"), ("mean_episode_length", "mean episode length (steps)"),
          ("estimator_vel_loss", "estimator velocity loss"), ("terrain_level", "terrain level"))


def read_log(path: Path) -> dict[str, list[float]]:
    if not path.is_file():
        raise PimdError(f"{path}: log not found")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or "iteration" not in rows[0]:
        raise PimdError(f"{path}: not a pimd-train log (no 'iteration' column)")
    return {k: [float(r[k]) if r[k] not in ("", None) else math.nan for r in rows] for k in rows[0]}


def plot(log: Path, out: Path) -> Path:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PimdError("plotting needs matplotlib (pip install matplotlib)") from None
    data = read_log(log)
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5))
    for ax, (key, title) in zip(axes.ravel(), PANELS):
        ax.plot(data["iteration"], data[key], lw=1.2)
        ax.set_title(title)
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
    fig.suptitle(f"pimd-train: {log}")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pimd.train.plot", description=__doc__.splitlines()[0])
    p.add_argument("log")
    p.add_argument("-o", "--out")
    a = p.parse_args(argv)
    log = Path(a.log)
    try:
        print(f"wrote {plot(log, Path(a.out) if a.out else log.with_name('curves.png'))}")
    except PimdError as e:
        print(f"pimd-train plot: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
