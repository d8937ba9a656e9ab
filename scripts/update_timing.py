"""Time the training loop's update on a run's own state, next to what the machine did meanwhile.

    python3 scripts/update_timing.py RUN_DIR [--updates 5] [--blocks 6] [--pause-s 5] [--threads 2] [--same-batch]
                                     [--eager] [--flush-denormals]

RUN_DIR is a ``simreal train`` run directory. It is copied to a temporary directory (resuming cuts a run's
metrics back to its checkpoint, so the run itself is never opened for writing), resumed there exactly as
``simreal train`` resumes (weights, Adam state, replay, generators), and its loop's update (replay sampling
included) is timed in blocks of ``--updates`` with ``--pause-s`` seconds between them. Each block's row gives
seconds per update, the process's CPU time over wall time (2.0 = both threads busy all along), the host's CPU
steal over the block (``models/cpu_steal.py``) and the process's major page faults. A slow block with high steal
is the host's neighbours; one with major faults is pages read back from disk; one with neither is the code.
``--same-batch`` feeds every update one replay batch (drawn once): if blocks still differ, the data is not why.

The update is timed as the run trained it: compiled (``DreamerAgent.compile_updates``) when the run was started with
``simreal train --compile``, eager otherwise; the first line says which. ``--eager`` times a compiled run's update
eagerly. The first, untimed update compiles (a minute or more on 2 cores; inductor's disk cache shortens it).
``--flush-denormals`` sets ``torch.set_flush_denormal(True)`` before timing: if blocks get faster, denormal floats
were slowing the update.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import resource
import shutil
import sys
import tempfile
import time

import gymnasium as gym
import torch

import simreal.sim  # noqa: F401  (registers the envs)
from simreal.models.config import Config
from simreal.models.cpu_steal import StealMeter
from simreal.models.train import Trainer


def trained_compiled(run_args: dict) -> bool:
    """Whether the run trained with ``simreal train --compile``: its saved ``compile`` argument (runs saved before
    the flag existed trained eagerly)."""
    return bool(run_args.get("compile", False))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=pathlib.Path)
    ap.add_argument("--updates", type=int, default=5, help="updates per block")
    ap.add_argument("--blocks", type=int, default=6)
    ap.add_argument("--pause-s", type=float, default=5.0, help="seconds between blocks")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--same-batch", action="store_true", help="every update gets one batch, sampled once")
    ap.add_argument("--eager", action="store_true", help="time a --compile run's update eagerly")
    ap.add_argument("--flush-denormals", action="store_true", help="torch.set_flush_denormal(True) before timing")
    args = ap.parse_args()
    for name in ("updates", "blocks", "threads"):
        if getattr(args, name) < 1:
            ap.error(f"--{name}: expected at least 1, got {getattr(args, name)}")
    if args.pause_s < 0:
        ap.error(f"--pause-s: expected seconds >= 0, got {args.pause_s}")
    saved = json.loads((args.run_dir / "config.json").read_text()) if (args.run_dir / "config.json").exists() else None
    if saved is None or "config" not in saved or "args" not in saved:
        ap.error(f"{args.run_dir}: expected a simreal train run directory (its config.json with 'config' and 'args')")
    run_compiled = trained_compiled(saved["args"])
    compiled = run_compiled and not args.eager
    torch.set_num_threads(args.threads)
    if args.flush_denormals and not torch.set_flush_denormal(True):
        ap.error("--flush-denormals: this CPU does not support flushing denormals (torch.set_flush_denormal)")
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = pathlib.Path(tmp) / "run"
        shutil.copytree(args.run_dir, run_dir, ignore=shutil.ignore_patterns("tb"))
        env_id, env_kwargs = saved["args"]["env"], saved["args"].get("env_kwargs") or {}
        trainer = Trainer(Config.from_dict(saved["config"]), saved["args"]["agent"],
                          lambda: gym.make(env_id, **env_kwargs), lambda: gym.make(env_id, **env_kwargs), run_dir,
                          seed=int(saved["args"]["seed"]), progress=False, print_fn=lambda s: print(s, file=sys.stderr),
                          compile_updates=compiled)
        if trainer.resumed_from is None:
            ap.error(f"{args.run_dir}: has no checkpoint to resume")
        if args.same_batch:
            batch = trainer._sample_batch()
            trainer._sample_batch = lambda: batch
        print(f"# update: {'compiled' if compiled else 'eager'}, "
              f"{'as the run trained' if compiled == run_compiled else 'the run trained compiled'}"
              f"{', denormals flushed' if args.flush_denormals else ''}", flush=True)
        trainer._update()  # the first update allocates, creates oneDNN primitives (and compiles): not timed
        print(f"{'block':>5} {'s/update':>9} {'cpu/wall':>9} {'steal':>7} {'major faults':>13}")
        for block in range(args.blocks):
            if block:
                time.sleep(args.pause_s)
            steal, faults0 = StealMeter(), resource.getrusage(resource.RUSAGE_SELF).ru_majflt
            t_wall, t_cpu = time.perf_counter(), time.process_time()
            for _ in range(args.updates):
                trainer._update()
            wall = time.perf_counter() - t_wall
            cpu, steal_frac = time.process_time() - t_cpu, steal.lap()
            faults = resource.getrusage(resource.RUSAGE_SELF).ru_majflt - faults0
            print(f"{block:>5} {wall / args.updates:>9.3f} {cpu / wall:>9.2f} "
                  f"{'n/a' if steal_frac is None else f'{steal_frac:.1%}':>7} "
                  f"{faults:>13}", flush=True)
        trainer.close()


if __name__ == "__main__":
    main()
