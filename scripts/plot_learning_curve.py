"""Plot a training run's evaluation return against env steps and wall-clock minutes.

    python3 scripts/plot_learning_curve.py RUN [RUN ...] OUT.png [--random-return R]
    python3 scripts/plot_learning_curve.py RUN [RUN ...] --table [--from-updates 2500] [--after-min 30]
    (either form: [--until-min 60] reads only each run's first 60 minutes of training)
    python3 scripts/plot_learning_curve.py RUN_A RUN_B --compare

Each RUN is a run dir (its metrics.jsonl, written by ``simreal train``) or a metrics file itself, e.g. the
``studies/learning/*.metrics.jsonl`` kept from runs whose dirs are gone. Draws eval/return
(mean of the evaluation episodes at each evaluation) and the training episodes' returns,
one colour per run; wall-clock minutes count from the run's first logged metric. A run that was stopped and
resumed (``simreal train`` on the same run dir) has a pause in its metrics: gaps between consecutive metrics longer
than ``--pause-s`` (default 300 s; an update logs every few seconds, an evaluation takes ~10 s) are taken out of
the time axis, so the minutes are minutes of training.

``--table`` prints, instead of a plot, the figures the study's tables quote, one markdown row per run: the
evaluations' count, the best and the first at or above ``--target`` (with its minute and update count), how many
reach it, how many of the evaluations from that first one on (it included) do, the median after ``--after-min``
minutes, and the median over a window of updates common to all the runs (from ``--from-updates`` to the fewest
updates any run reached), which compares runs on machines of different speed.

``--compare`` checks whether one run repeats another (the same command rerun, e.g. on another machine or for a
few minutes as a replica check): it reads both runs' metrics row by row in the order they were written, every
value but the timings (the ``time*`` keys), and prints one line: how many rows the two have in common, whether
their prefill episodes' returns are equal, and either that all common rows are equal (to how many updates and
evaluations) or the first row that differs, its updates and the keys that differ. Like ``cmp``, it exits 0 when
the common rows are all equal and 1 when they differ.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import statistics

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def training_minutes(times_s: list[float], pause_s: float) -> list[float]:
    """Minutes since the first time, with every gap longer than ``pause_s`` between consecutive times removed."""
    order = sorted(range(len(times_s)), key=times_s.__getitem__)
    out = [0.0] * len(times_s)
    elapsed_s, previous = 0.0, None
    for i in order:
        if previous is not None:
            gap = times_s[i] - previous
            elapsed_s += gap if gap <= pause_s else 0.0
        out[i], previous = elapsed_s / 60.0, times_s[i]
    return out


def metrics_file(run: pathlib.Path) -> pathlib.Path:
    """RUN's metrics: RUN itself when it is a file, else RUN/metrics.jsonl; a clear error when there is none."""
    path = run if run.is_file() else run / "metrics.jsonl"
    if not path.is_file():
        raise SystemExit(f"{run}: expected a simreal train run dir with metrics.jsonl, or a metrics .jsonl file")
    return path


def read_rows(run: pathlib.Path) -> list[dict]:
    """RUN's metrics rows in the order written; a clear error naming the file and line of one that is not JSON."""
    metrics = metrics_file(run)
    rows = []
    for number, line in enumerate(metrics.read_text().splitlines(), start=1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as error:
                raise SystemExit(f"{metrics}:{number}: expected one JSON object per line ({error.msg})") from None
    return rows


def read_run(run: pathlib.Path, pause_s: float,
             until_min: float | None = None) -> tuple[list[dict], list[dict], int]:
    """RUN's evaluation rows and training-episode rows (prefill left out), each with its ``minutes`` of training,
    and the most updates any of its metrics records; with ``until_min``, only the rows of its first ``until_min``
    minutes of training (a run resumed for a second hour read as it stood after the first)."""
    rows = [r for r in read_rows(run) if "time_s" in r]
    if not rows:
        raise SystemExit(f"{metrics_file(run)}: no metrics yet")
    for r, minutes in zip(rows, training_minutes([r["time_s"] for r in rows], pause_s)):
        r["minutes"] = minutes
    if until_min is not None:
        rows = [r for r in rows if r["minutes"] <= until_min]
    evals = [r for r in rows if "eval/return" in r]
    train = [r for r in rows if "episode/return" in r and not r.get("episode/prefill")]
    return evals, train, max((r.get("updates", 0) for r in rows), default=0)


def summary(evals: list[dict], target: float, after_min: float, updates_window: tuple[int, int]) -> dict:
    """The study's figures of one run's evaluations (see the module docstring); None where there is nothing."""
    returns = [r["eval/return"] for r in evals]
    best = max(evals, key=lambda r: r["eval/return"], default=None)
    i_first = next((i for i, r in enumerate(evals) if r["eval/return"] >= target), None)
    first = None if i_first is None else evals[i_first]
    since_first = [] if i_first is None else returns[i_first:]
    late = [r["eval/return"] for r in evals if r["minutes"] >= after_min]
    lo, hi = updates_window
    window = [r["eval/return"] for r in evals if lo <= r.get("updates", -1) <= hi]
    return {"evals": len(evals), "best": best, "first": first, "at_target": sum(x >= target for x in returns),
            "since_first": len(since_first), "at_target_since_first": sum(x >= target for x in since_first),
            "median_after": statistics.median(late) if late else None,
            "median_window": statistics.median(window) if window else None, "window_evals": len(window)}


def _same(x, y) -> bool:
    """Equal, digit for digit; two NaNs (a loss that was NaN in both runs) count as equal."""
    return x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))


def _untimed(row: dict) -> dict:
    return {k: v for k, v in row.items() if not k.startswith("time")}


def compare_runs(rows_a: list[dict], rows_b: list[dict]) -> dict:
    """Run A's metrics rows against run B's, in the order written, every value but the timings (keys ``time*``):
    the rows in common, how many lead equal, the first that differs (its index, A's updates there and the keys
    whose values differ or that one row lacks) and whether the prefill episodes' returns are equal."""
    common = min(len(rows_a), len(rows_b))
    first = None
    for i in range(common):
        a, b = _untimed(rows_a[i]), _untimed(rows_b[i])
        keys = sorted(k for k in a.keys() | b.keys() if k not in a or k not in b or not _same(a[k], b[k]))
        if keys:
            first = {"row": i, "updates": rows_a[i].get("updates"), "keys": keys}
            break
    equal = common if first is None else first["row"]
    prefill = [[r["episode/return"] for r in rows if r.get("episode/prefill")] for rows in (rows_a, rows_b)]
    return {"rows": (len(rows_a), len(rows_b)), "common": common, "equal": equal, "first_differing": first,
            "equal_updates": rows_a[equal - 1].get("updates") if equal else None,
            "equal_evals": sum("eval/return" in r for r in rows_a[:equal]),
            "prefill": tuple(len(p) for p in prefill),
            "prefill_equal": len(prefill[0]) == len(prefill[1]) and all(map(_same, *prefill))}


def print_compare(runs: list[pathlib.Path], labels: list[str]) -> bool:
    """Print compare_runs's line for two runs; True when all their common rows are equal."""
    rows = [read_rows(run) for run in runs]
    for run, run_rows in zip(runs, rows):
        if not run_rows:
            raise SystemExit(f"{metrics_file(run)}: no metrics rows to compare")
    c = compare_runs(*rows)
    n_a, n_b = c["prefill"]
    prefill = (f"prefill returns {'equal' if c['prefill_equal'] else 'differ'} ({n_a} and {n_b} episodes)"
               if n_a or n_b else "no prefill episodes")
    head = (f"{labels[0]} against {labels[1]}, timings apart: {c['common']:,} rows in common "
            f"({c['rows'][0]:,} and {c['rows'][1]:,} in all); {prefill}; ")
    reached = ("" if c["equal_updates"] is None else f", to {c['equal_updates']:,} updates"
               + (f" and {c['equal_evals']} evaluations" if c["equal_evals"] else ""))
    first = c["first_differing"]
    if first is None:
        print(head + f"all {c['common']:,} equal{reached}")
        return True
    keys = ", ".join(first["keys"][:4]) + (f" and {len(first['keys']) - 4} more" if len(first["keys"]) > 4 else "")
    updates = "updates not logged" if first["updates"] is None else f"{first['updates']:,} updates"
    print(head + f"{c['equal']:,} equal{reached}, then row {first['row'] + 1:,} ({updates}) differs in {keys}")
    return False


def _at(row: dict | None) -> str:
    if row is None:
        return "never"
    updates = f"{row['updates']:,} updates" if "updates" in row else "updates not logged"
    return f"{row['eval/return']:.1f} at {row['minutes']:.1f} min, {updates}"


def print_table(runs: list[pathlib.Path], labels: list[str], args: argparse.Namespace) -> None:
    loaded, last_updates = zip(*(read_run(run, args.pause_s, args.until_min)[::2] for run in runs))
    window = (int(args.from_updates), min(last_updates))
    if window[0] > window[1]:
        raise SystemExit(f"--from-updates {window[0]}: expected at most the fewest updates of any run "
                         f"({window[1]}, {runs[last_updates.index(window[1])]})")
    med = lambda x: "–" if x is None else f"{x:.1f}"  # noqa: E731
    print(f"| run | evals | updates | best | first ≥ {args.target:g} | evals ≥ {args.target:g} | "
          f"≥ {args.target:g} from the first on | median after {args.after_min:g} min | "
          f"median, {window[0]:,}–{window[1]:,} updates |")
    print("|---|---:|---:|---|---|---:|---:|---:|---:|")
    for name, evals, updates in zip(labels, loaded, last_updates):
        s = summary(evals, args.target, args.after_min, window)
        since = f"{s['at_target_since_first']} of {s['since_first']}" if s["first"] is not None else "–"
        print(f"| {name} | {s['evals']} | {updates:,} | {_at(s['best'])} | {_at(s['first'])} | {s['at_target']} | "
              f"{since} | {med(s['median_after'])} | {med(s['median_window'])} ({s['window_evals']}) |")


def draw(run_dirs: list[pathlib.Path], labels: list[str], args: argparse.Namespace, width_in: float = 11.0):
    """The two panels (return against env steps and against training minutes) and one legend below both, in as
    many columns (3 at most) as fit the figure's width: long labels that would run off its edges take fewer."""
    fig, axes = plt.subplots(1, 2, figsize=(width_in, 4))
    for i, (run_dir, name) in enumerate(zip(run_dirs, labels)):
        evals, train, _ = read_run(run_dir, args.pause_s, args.until_min)
        # matplotlib's default cycle repeats after 10 colours; tab20 keeps up to 20 runs apart.
        color = f"C{i}" if len(run_dirs) <= 10 else plt.get_cmap("tab20")(i % 20)
        for ax, key in ((axes[0], "step"), (axes[1], "minutes")):
            ax.plot([r[key] for r in train], [r["episode/return"] for r in train], ".", color=color, alpha=0.25)
            ax.plot([r[key] for r in evals], [r["eval/return"] for r in evals], "o-", color=color, ms=3,
                    label=name)
    for ax, label in ((axes[0], "env steps"), (axes[1], "minutes of training (wall clock)")):
        if args.random_return is not None:
            ax.axhline(args.random_return, color="gray", ls="--", label="random policy")
        ax.axhline(args.target, color="green", ls=":", label=f"target {args.target:g}")
        ax.set_xlabel(label)
        ax.set_ylabel("return")
        ax.grid(alpha=0.3)
    fig.suptitle("DayDreaming, cpu preset, simreal/Reach-sim-v0 (lines: eval, mean of 3 episodes; dots: train episodes)",
                 fontsize=10)
    # One legend below both panels, so that it hides no curve however many runs there are.
    handles, names = axes[0].get_legend_handles_labels()
    renderer = fig.canvas.get_renderer()
    for columns in (3, 2, 1):
        legend = fig.legend(handles, names, loc="lower center", ncol=columns, fontsize=7, frameon=False)
        if columns == 1 or legend.get_window_extent(renderer).width <= fig.bbox.width:
            break
        legend.remove()
    # The figure grows by the legend's own height (its font is in points, so its inches do not change with the
    # figure's size) and a 0.1 in margin, rounded up to 0.01 in (a whole pixel at the 100 dpi it is saved at); the
    # panels keep their 4 in above it.
    legend_in = math.ceil(100 * (legend.get_window_extent(renderer).height / fig.dpi + 0.1)) / 100
    fig.set_size_inches(width_in, 4 + legend_in)
    fig.tight_layout(rect=(0, legend_in / (4 + legend_in), 1, 1))
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", type=pathlib.Path, nargs="+",
                        help="RUN [RUN ...] OUT.png, RUN [RUN ...] with --table, or RUN_A RUN_B with --compare "
                             "(RUN: run dir or metrics file)")
    parser.add_argument("--random-return", type=float, default=None, help="draw the random policy's return")
    parser.add_argument("--target", type=float, default=150.0, help="draw the target return (paper Table I level)")
    parser.add_argument("--labels", nargs="*", default=None, help="one label per run (default: the run dirs)")
    parser.add_argument("--pause-s", type=float, default=300.0,
                        help="gaps between metrics longer than this (a stopped and resumed run) leave the time axis")
    parser.add_argument("--until-min", type=float, default=None,
                        help="only each run's first UNTIL_MIN minutes of training (compare runs of different length)")
    parser.add_argument("--table", action="store_true", help="print the runs' summary table instead of plotting")
    parser.add_argument("--compare", action="store_true",
                        help="RUN_A RUN_B: does A repeat B row by row, timings apart (exit 1 where a row differs)")
    parser.add_argument("--after-min", type=float, default=30.0, help="--table: median of the evaluations after this")
    parser.add_argument("--from-updates", type=int, default=2500,
                        help="--table: the common update window starts here and ends at the fewest updates of any run")
    args = parser.parse_args()
    if args.compare and args.table:
        raise SystemExit("--compare and --table: expected one of them")
    if args.compare and len(args.paths) != 2:
        raise SystemExit(f"--compare: expected two runs, RUN_A RUN_B, got {len(args.paths)} paths")
    if args.table or args.compare:
        run_dirs, out = args.paths, None
    elif len(args.paths) < 2:
        raise SystemExit("expected RUN [RUN ...] OUT.png (or RUN [RUN ...] --table)")
    else:
        run_dirs, out = args.paths[:-1], args.paths[-1]
    if args.until_min is not None and not args.until_min > 0:
        raise SystemExit(f"--until-min: expected minutes > 0, got {args.until_min}")
    labels = args.labels or [str(d) for d in run_dirs]
    if len(labels) != len(run_dirs):
        raise SystemExit(f"--labels: expected {len(run_dirs)} labels, got {len(labels)}")
    if args.compare:
        raise SystemExit(0 if print_compare(run_dirs, labels) else 1)
    if out is None:
        print_table(run_dirs, labels, args)
        return
    fig = draw(run_dirs, labels, args)
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
