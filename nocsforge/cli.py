"""The ``nocsforge`` console command: one subcommand per job.

Each subcommand lives in the module that does the work and provides
``add_arguments(parser)`` and ``run(args) -> int`` (or ``add_<name>_arguments`` /
``run_<name>`` where one module serves several). The imports below are explicit but made
inside small loader functions, so only the chosen subcommand's module is imported:
``nocsforge generate`` does not pay for importing torch. This module is the top layer: it
may import every package, and nothing imports it.
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from types import ModuleType


def _generate() -> ModuleType:
    from datagen import cli_generate
    return cli_generate


def _assets() -> ModuleType:
    from datagen import assets_audit
    return assets_audit


def _export() -> ModuleType:
    from datagen import export_bop

    return export_bop


def _train() -> ModuleType:
    from training import train
    return train


def _predict() -> ModuleType:
    from training import predict
    return predict


def _evaluate() -> ModuleType:
    from training import evaluate
    return evaluate


def _audit() -> ModuleType:
    from studies import audit
    return audit


def _transfer() -> ModuleType:
    from studies import transfer
    return transfer


def _prior() -> ModuleType:
    from training.priors import command
    return command


def _models() -> ModuleType:
    from training.models import listing
    return listing


def _gap() -> ModuleType:
    from studies.gap import command
    return command


def _view() -> ModuleType:
    from studies.view import command
    return command


def _categories() -> ModuleType:
    from nocsforge_core import category_import
    return category_import


def _fit() -> ModuleType:
    from studies.fit import command
    return command


# name -> (module loader, one-line help)
COMMANDS: dict[str, tuple[Callable[[], ModuleType], str]] = {
    "generate": (_generate, "generate a CAMERA25-style dataset"),
    "inspect": (_generate, "validate a dataset and print statistics"),
    "assets": (_assets, "audit a mesh library: contact sheet, HTML cards and assets.json"),
    "export": (_export, "write a dataset in another format (--format bop: the BOP format of bop_toolkit)"),
    "train": (_train, "train a pose/size estimator from a config"),
    "predict": (_predict, "write NOCS-format predictions for a dataset"),
    "evaluate": (_evaluate, "NOCS evaluation of a results folder"),
    "audit": (_audit, "augmentation audit: variants x seeds, trained and evaluated, with a report"),
    "transfer": (_transfer, "synthetic-to-real transfer: train on sources, report the gap on targets"),
    "gap": (_gap, "domain-gap report between two datasets"),
    "view": (_view, "dataset browser: one offline HTML page of a dataset's distributions, frames and skips"),
    "prior": (_prior, "category shape priors from a dataset's training models (.npz)"),
    "models": (_models, "list the registered estimators: inputs, parameters, symmetry, faithfulness"),
    "fit": (_fit, "fit a scene's depth sensor and harmonisation to a target's RGB-D frames"),
    "categories": (_categories, "show a category set, or import one from Omni6DPose / HouseCat6D files"),
}


def _entry(name: str):
    mod = COMMANDS[name][0]()
    add = getattr(mod, f"add_{name}_arguments", None) or mod.add_arguments
    run = getattr(mod, f"run_{name}", None) or mod.run
    return add, run


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nocsforge", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == only:
            add, run = _entry(name)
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
