"""``nocsforge models``: the registered estimators, what each one needs and how faithful it is.

    nocsforge models [--json]

One block per entry of :data:`training.models.registry.MODELS`: inputs (points, and rgb /
prior / K / model_points when declared), the parameter count at the default ``Config``, the
symmetric category set, the faithful flag with its departures (each with the switch that turns
it off, where there is one), the reference, and its recipes (``configs/models/<name>.yaml``) in
the papers' units: batch, total optimiser steps, steps per epoch, and the published figure each
follows with its source (the recipe's ``reference`` block). ``--json`` prints a list of objects
with the same fields for scripts.
"""
from __future__ import annotations

import argparse
import json
import sys

import torch

from nocsforge_core.categories import BY_ID, is_symmetric
from nocsforge_core.resources import builtin_path
from training.config import recipe_names, recipe_summary
from training.models.registry import MODELS


def recipes(name: str) -> list[dict]:
    """The recipes of model ``name`` (its built-in ``configs/models/<name>.yaml``), each as
    :func:`training.config.recipe_summary` gives it; [] when the model has no recipe file."""
    path = builtin_path(f"configs/models/{name}.yaml")
    if not path.is_file():
        return []
    return [recipe_summary(path, r) for r in recipe_names(path)]


def describe(name: str) -> dict:
    """The listing entry of one registered model (builds it at its default config)."""
    cls = MODELS[name]
    with torch.random.fork_rng(devices=[]):
        model = cls(cls.Config())
    inputs = ["points"] + [k for k, on in (("rgb", cls.needs_rgb), ("prior", cls.needs_prior),
                                            ("K", cls.needs_intrinsics), ("model_points", cls.needs_model_points)) if on]
    if cls.symmetric_ids is None:
        sym = sorted(c.name for i, c in BY_ID.items() if is_symmetric(i, True)) + \
            [f"{c.name} (handle hidden)" for i, c in BY_ID.items() if is_symmetric(i, False) and not is_symmetric(i, True)]
    else:
        sym = [BY_ID[i].name for i in sorted(cls.symmetric_ids)]
    return {"name": name, "inputs": inputs, "parameters": int(sum(p.numel() for p in model.parameters())),
            "symmetric": sym, "faithful": cls.faithful, "departures": list(cls.departures),
            "reference": cls.reference, "class": f"{cls.__module__}.{cls.__qualname__}", "recipes": recipes(name)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print a JSON list instead of text")


def run(args: argparse.Namespace) -> int:
    rows = [describe(name) for name in MODELS]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        print(f"{r['name']}  ({r['class']})")
        print(f"  inputs:     {', '.join(r['inputs'])}")
        print(f"  parameters: {r['parameters']:,} (default config)")
        print(f"  symmetric:  {', '.join(r['symmetric']) or 'none'}")
        print(f"  faithful:   {r['faithful']}")
        for d in r["departures"]:
            print(f"    - {d}")
        print(f"  reference:  {r['reference'] or '-'}")
        for rc in r["recipes"]:
            steps = f"{rc['total_steps']:,} steps" if rc["total_steps"] else f"{rc['epochs']} passes over the data"
            pub = rc["published"] or {}
            print(f"  recipe {rc['recipe']}: batch {rc['batch']}, {steps}"
                  + (f" ({rc['epoch_steps']:,} per epoch)" if rc["epoch_steps"] else "")
                  + (f"; follows {pub['figure']} ({pub['source']})" if pub else ""))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nocsforge models", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
