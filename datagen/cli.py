"""The ``nocsforge`` console command.

Each subcommand lives in the module that does the work and provides
``add_arguments(parser)`` and ``run(args) -> int``; only the chosen subcommand's module is
imported, so ``nocsforge generate`` does not pay for importing torch.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "generate": ("datagen.cli_generate", "generate a CAMERA25-style dataset"),
    "inspect": ("datagen.cli_generate", "validate a dataset and print statistics"),
    "train": ("training.train", "train a pose/size estimator from a config"),
    "predict": ("training.predict", "write NOCS-format predictions for a dataset"),
    "evaluate": ("training.evaluate", "NOCS evaluation of a results folder"),
    "audit": ("training.audit", "augmentation audit: variants x seeds, trained and evaluated, with a report"),
    "transfer": ("training.transfer", "synthetic-to-real transfer: train on sources, report the gap on targets"),
    "gap": ("training.gap", "domain-gap report between two datasets"),
}


def _module(name: str):
    mod = importlib.import_module(COMMANDS[name][0])
    # A module serving several commands exposes add_<name>_arguments / run_<name>.
    add = getattr(mod, f"add_{name}_arguments", None) or mod.add_arguments
    run = getattr(mod, f"run_{name}", None) or mod.run
    return add, run


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nocsforge", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == only:
            add, run = _module(name)
            add(p)
            p.set_defaults(_run=run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    only = argv[0] if argv and argv[0] in COMMANDS else None
    parser = build_parser(only)
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
