"""The ``simreal`` command: tyro subcommands over typed dataclass configs.

Each subcommand's config lives with the layer that runs it; this module only
dispatches, and imports the heavy layers lazily so ``simreal --help`` is fast.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

import tyro

from simreal.dashboard import DashboardArgs
from simreal.data.collect import CollectArgs
from simreal.models.evaluate import EvalArgs
from simreal.models.train import TrainArgs
from simreal.study.demo import DemoArgs, run_demo
from simreal.study.gap_report import GapArgs


def _load_checkpoint_policy(path: Path):
    """``simreal collect --policy CKPT``: the models layer's loader, injected so the data layer never imports it."""
    from simreal.models import load_policy

    return load_policy(path)


def _parse_then_validate(cls: type, argv: list[str], prog: str) -> Any:
    """Parse ``argv`` into ``cls`` with tyro, then run ``cls``'s ``__post_init__`` validation outside tyro.

    tyro catches a ``ValueError`` raised while it constructs a config and prints
    it in a multi-line box; parsing into a copy of ``cls`` without
    ``__post_init__`` and constructing ``cls`` afterwards lets that error reach
    :func:`main`, which prints it as one line.
    """
    unvalidated = dataclasses.dataclass(type(cls.__name__, (cls,), {
        "__post_init__": lambda self: None, "__doc__": cls.__doc__,
        "__module__": cls.__module__, "__qualname__": cls.__qualname__}))
    parsed = tyro.cli(unvalidated, args=argv, prog=prog)
    return cls(**{f.name: getattr(parsed, f.name) for f in dataclasses.fields(cls) if f.init})


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``simreal`` console script."""
    commands = {
        "demo": DemoArgs,
        "collect": CollectArgs,
        "gap": GapArgs,
        "train": TrainArgs,
        "evaluate": EvalArgs,
        "dashboard": DashboardArgs,
    }
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        if argv and argv[0] in commands:
            args = _parse_then_validate(commands[argv[0]], argv[1:], prog=f"simreal {argv[0]}")
        else:  # --help, or no / an unknown subcommand: tyro prints the listing or the error
            args = tyro.extras.subcommand_cli_from_dict(commands, args=argv, prog="simreal")
    except ValueError as e:  # config validation (__post_init__) failures: one line, no traceback
        print(f"simreal: error: {e}", file=sys.stderr)
        return 2
    try:
        if isinstance(args, DemoArgs):
            run_demo(args)
            from simreal.dashboard import dashboard_command

            print(f"inspect the episodes in a browser:  {dashboard_command([args.out])}")
        elif isinstance(args, CollectArgs):
            from simreal.data.collect import run_collect

            run_collect(args, checkpoint_loader=_load_checkpoint_policy)
        elif isinstance(args, GapArgs):
            from simreal.study.gap_report import run_gap_report

            run_gap_report(args)
        elif isinstance(args, TrainArgs):
            from simreal.models.train import run_train

            run_train(args)
        elif isinstance(args, EvalArgs):
            from simreal.models.evaluate import run_evaluate

            run_evaluate(args)
        elif isinstance(args, DashboardArgs):
            from simreal import dashboard

            dashboard.run_dashboard(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"simreal: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
