"""Plot a training run's evaluation return against env steps and wall-clock minutes.

    python3 scripts/plot_learning_curve.py RUN_DIR OUT.png [--random-return R]

Reads RUN_DIR/metrics.jsonl (written by ``simreal train``) and draws eval/return
(mean of the evaluation episodes at each evaluation) and the training episodes' returns.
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
    parser.add_argument("run_dir", type=pathlib.Path)
    parser.add_argument("out", type=pathlib.Path)
    parser.add_argument("--random-return", type=float, default=None, help="draw the random policy's return")
    parser.add_argument("--target", type=float, default=150.0, help="draw the target return (paper Table I level)")
    args = parser.parse_args()
    rows = [json.loads(line) for line in (args.run_dir / "metrics.jsonl").read_text().splitlines() if line.strip()]
    if not rows:
        raise SystemExit(f"{args.run_dir / 'metrics.jsonl'}: no metrics yet")
    t0 = min(r["time_s"] for r in rows if "time_s" in r)
    evals = [r for r in rows if "eval/return" in r]
    train = [r for r in rows if "episode/return" in r and not r.get("episode/prefill")]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key, label in ((axes[0], "step", "env steps"), (axes[1], "time_s", "wall-clock minutes")):
        conv = (lambda r: r[key]) if key == "step" else (lambda r: (r[key] - t0) / 60.0)
        ax.plot([conv(r) for r in train], [r["episode/return"] for r in train], ".", alpha=0.4, label="train episodes")
        ax.plot([conv(r) for r in evals], [r["eval/return"] for r in evals], "o-", label="eval (mean of 3)")
        if args.random_return is not None:
            ax.axhline(args.random_return, color="gray", ls="--", label="random policy")
        ax.axhline(args.target, color="green", ls=":", label=f"target {args.target:g}")
        ax.set_xlabel(label)
        ax.set_ylabel("return")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(str(args.run_dir))
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
