"""Plot a training run's evaluation return against env steps and wall-clock minutes.

    python3 scripts/plot_learning_curve.py RUN_DIR [RUN_DIR ...] OUT.png [--random-return R]

Reads each RUN_DIR/metrics.jsonl (written by ``simreal train``) and draws eval/return
(mean of the evaluation episodes at each evaluation) and the training episodes' returns,
one colour per run; wall-clock minutes count from the run's first logged metric.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", type=pathlib.Path, nargs="+", help="RUN_DIR [RUN_DIR ...] OUT.png")
    parser.add_argument("--random-return", type=float, default=None, help="draw the random policy's return")
    parser.add_argument("--target", type=float, default=150.0, help="draw the target return (paper Table I level)")
    parser.add_argument("--labels", nargs="*", default=None, help="one label per run (default: the run dirs)")
    args = parser.parse_args()
    if len(args.paths) < 2:
        raise SystemExit("expected RUN_DIR [RUN_DIR ...] OUT.png")
    run_dirs, out = args.paths[:-1], args.paths[-1]
    labels = args.labels or [str(d) for d in run_dirs]
    if len(labels) != len(run_dirs):
        raise SystemExit(f"--labels: expected {len(run_dirs)} labels, got {len(labels)}")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for i, (run_dir, name) in enumerate(zip(run_dirs, labels)):
        metrics = run_dir / "metrics.jsonl"
        if not metrics.is_file():
            raise SystemExit(f"{metrics}: no such file (not a simreal train run dir?)")
        rows = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
        if not rows:
            raise SystemExit(f"{metrics}: no metrics yet")
        t0 = min(r["time_s"] for r in rows if "time_s" in r)
        evals = [r for r in rows if "eval/return" in r]
        train = [r for r in rows if "episode/return" in r and not r.get("episode/prefill")]
        color = f"C{i}"
        for ax, key in ((axes[0], "step"), (axes[1], "time_s")):
            conv = (lambda r: r["step"]) if key == "step" else (lambda r, t0=t0: (r["time_s"] - t0) / 60.0)
            ax.plot([conv(r) for r in train], [r["episode/return"] for r in train], ".", color=color, alpha=0.25)
            ax.plot([conv(r) for r in evals], [r["eval/return"] for r in evals], "o-", color=color, ms=3,
                    label=f"{name}: eval (mean of 3); dots: train episodes")
    for ax, label in ((axes[0], "env steps"), (axes[1], "wall-clock minutes")):
        if args.random_return is not None:
            ax.axhline(args.random_return, color="gray", ls="--", label="random policy")
        ax.axhline(args.target, color="green", ls=":", label=f"target {args.target:g}")
        ax.set_xlabel(label)
        ax.set_ylabel("return")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("DayDreaming, cpu preset, simreal/Reach-sim-v0")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
