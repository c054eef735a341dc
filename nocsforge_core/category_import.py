"""Category sets from the files of the datasets users already have, and ``nocsforge categories``.

- Omni6DPose (Zhang et al., ECCV 2024; its API ``cutoop``): ``Meta/obj_meta.json`` holds
  ``class_list`` (``name``, ``label``, ``instance_ids``) and ``instance_dict`` (per object:
  ``class_label``, ``class_name``, ``dimensions``, and ``tag.symmetry``: ``any`` (bool, a
  sphere) and ``x`` / ``y`` / ``z`` each ``none``, ``any`` (continuous about that axis),
  ``half`` (2-fold) or ``quarter`` (4-fold)). A category takes the symmetry most of its
  objects carry (the others are counted in the notes); ids are 1..N in label order.
- HouseCat6D (Jung et al., CVPR 2024): the scenes' ``meta.txt`` lines ``inst_id class_id
  model_name`` (a model ``<category>-<name>``, its mesh in
  ``obj_models_small_size_final/<category>/``) give the class ids; the symmetries and sizes of
  the categories nocsforge knows come from the built-in ``housecat6d`` set.

Both read only the files named (JSON and text, never code), with size bounds, and return the
set with one note per thing the set cannot say exactly. Facts of the formats, not their code.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from nocsforge_core.category_set import CategorySet, category_set_from_dict, load_category_set
from nocsforge_core.errors import ConfigError

MAX_JSON_BYTES = 256 << 20  # Omni6DPose's obj_meta.json is a few MB; a bound on what is parsed
MAX_META_BYTES = 1 << 20
MAX_SCENES = 500
_ORDER = {"half": 2, "quarter": 4}
_UNIT = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}


def _folder_name(text: str, taken: set[str]) -> str:
    """A category name (a folder name) from a dataset's class name, unique among ``taken``."""
    base = re.sub(r"[^a-z0-9_-]+", "_", str(text).strip().lower()).strip("_-") or "class"
    base = base if base[0].isalnum() else f"c{base}"
    name, k = base, 2
    while name in taken or name == "distractor":
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


def symmetry_from_omni6dpose(label: dict) -> tuple[dict, str | None]:
    """(a :class:`~nocsforge_core.symmetry.Symmetry` mapping, a note or None) of one
    Omni6DPose symmetry label ``{any, x, y, z}``."""
    axes = {k: str(label.get(k, "none")) for k in "xyz"}
    bad = {k: v for k, v in axes.items() if v not in ("none", "any", "half", "quarter")}
    if bad or not isinstance(label.get("any", False), bool):
        raise ValueError(f"symmetry label {label}: expected any: bool and x / y / z in none, any, half, quarter")
    continuous = [k for k, v in axes.items() if v == "any"]
    if label.get("any") or len(continuous) >= 2:
        return {"kind": "continuous_y"}, "rotation-invariant about every axis (a sphere): taken as continuous about y"
    note = None
    if continuous and continuous[0] != "y":
        note = (f"continuous about {continuous[0]}: nocsforge's continuous symmetry is about y (the up axis); "
                f"left out")
    discrete = [{"axis": _UNIT[k], "order": _ORDER[v]} for k, v in axes.items() if v in _ORDER]
    if continuous == ["y"]:
        keep = [d for d in discrete if d["axis"] != _UNIT["y"] and d["order"] == 2]
        if len(keep) < len([d for d in discrete if d["axis"] != _UNIT["y"]]):
            note = "a quarter turn about x or z does not keep a continuous y axis: left out"
        return ({"kind": "continuous_y", "axes": keep} if keep else {"kind": "continuous_y"}), note
    if discrete:
        return {"kind": "discrete", "axes": discrete}, note
    return {"kind": "none"}, note


def _read_json(path: Path):
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected Omni6DPose's Meta/obj_meta.json)")
    if path.stat().st_size > MAX_JSON_BYTES:
        raise ValueError(f"{path}: {path.stat().st_size} bytes, more than {MAX_JSON_BYTES >> 20} MB")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not JSON ({e})") from None


def from_omni6dpose(path: str | Path, name: str = "omni6dpose") -> tuple[CategorySet, list[str]]:
    """The category set of an Omni6DPose ``obj_meta.json`` (module docstring) and its notes."""
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("class_list"), list) \
            or not isinstance(data.get("instance_dict"), dict):
        raise ValueError(f"{path}: expected a mapping with 'class_list' (a list) and 'instance_dict' (a mapping)")
    classes = []
    for i, c in enumerate(data["class_list"]):
        if not isinstance(c, dict) or not isinstance(c.get("label"), int) or "name" not in c:
            raise ValueError(f"{path}: class_list[{i}] needs 'name' and an integer 'label', got {str(c)[:80]}")
        classes.append(c)
    classes.sort(key=lambda c: c["label"])
    labels = [c["label"] for c in classes]
    if len(set(labels)) != len(labels):
        raise ValueError(f"{path}: class_list repeats labels {sorted(k for k, n in Counter(labels).items() if n > 1)}")
    by_label: dict[int, list[dict]] = {lab: [] for lab in labels}
    for oid, obj in data["instance_dict"].items():
        if isinstance(obj, dict) and obj.get("class_label") in by_label:
            by_label[obj["class_label"]].append(obj)
    notes, cats, taken = [], [], set()
    for k, c in enumerate(classes, start=1):
        cname = _folder_name(c["name"], taken)
        objs = by_label[c["label"]]
        labels_seen = [json.dumps((o.get("tag") or {}).get("symmetry"), sort_keys=True) for o in objs
                       if isinstance((o.get("tag") or {}).get("symmetry"), dict)]
        sym = {"kind": "none"}
        if labels_seen:
            common, n = Counter(labels_seen).most_common(1)[0]
            try:
                sym, note = symmetry_from_omni6dpose(json.loads(common))
            except ValueError as e:
                raise ValueError(f"{path}: class {c['name']!r}: {e}") from None
            if note:
                notes.append(f"{cname}: {note}")
            if n < len(labels_seen):
                notes.append(f"{cname}: {len(labels_seen) - n} of {len(labels_seen)} objects carry another "
                             f"symmetry label than the category's {common}")
        else:
            notes.append(f"{cname}: no object with a symmetry label: none")
        entry = {"name": cname, "id": k, "symmetry": sym}
        diag = [float(np.linalg.norm(o["dimensions"])) for o in objs
                if isinstance(o.get("dimensions"), list) and len(o["dimensions"]) == 3
                and all(isinstance(v, (int, float)) for v in o["dimensions"])]
        if diag and 0.005 < min(diag) and max(diag) < 5.0:  # metres: the objects' own size range
            entry["diagonal_range_m"] = [round(min(diag), 4), round(max(diag), 4)]
        cats.append(entry)
    if not cats:
        raise ValueError(f"{path}: class_list is empty")
    contiguous = labels == list(range(labels[0], labels[0] + len(labels)))
    desc = (f"imported from {path.name} (Omni6DPose); id = label {'+ ' + str(1 - labels[0]) if contiguous else 'rank'}"
            f"{'' if contiguous else ' (labels are not contiguous)'}")
    return category_set_from_dict({"name": name, "description": desc, "categories": cats}, str(path)), notes


def _read_meta(path: Path) -> list[tuple[int, str]]:
    if path.stat().st_size > MAX_META_BYTES:
        raise ValueError(f"{path}: {path.stat().st_size} bytes, more than a meta.txt holds")
    out = []
    for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 3 or not parts[1].lstrip("-").isdigit():
            raise ValueError(f"{path}:{n}: expected 'inst_id class_id model_name', got {line[:80]!r}")
        out.append((int(parts[1]), parts[2]))
    return out


def from_housecat6d(root: str | Path, name: str = "housecat6d") -> tuple[CategorySet, list[str]]:
    """The category set of a HouseCat6D folder (module docstring) and its notes."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder (expected the HouseCat6D root with scene*/meta.txt)")
    metas = sorted(root.glob("*scene*/meta.txt"))[:MAX_SCENES]
    if not metas:
        raise FileNotFoundError(f"{root}: no */meta.txt of a scene folder (scene01/meta.txt, val_scene1/...)")
    models = root / "obj_models_small_size_final"
    ids: dict[int, str] = {}
    seen: dict[str, tuple[int, Path]] = {}  # name -> (its id, where first seen)
    for meta in metas:
        for cls_id, model in _read_meta(meta):
            if cls_id <= 0:
                continue  # background / unlabelled
            folder = model.split("-")[0]
            cat = folder if not models.is_dir() or (models / folder).is_dir() else None
            if cat is None:
                raise ValueError(f"{meta}: model {model!r} has no folder {models / folder}")
            if ids.get(cls_id, cat) != cat:
                raise ValueError(f"{meta}: class {cls_id} is {cat!r} here but {ids[cls_id]!r} in another scene")
            first = seen.setdefault(cat, (cls_id, meta))
            if first[0] != cls_id:
                raise ValueError(f"{meta}: {cat!r} is class {cls_id} here but class {first[0]} in {first[1]}")
            ids[cls_id] = cat
    known = load_category_set("housecat6d")
    notes = []
    for cid, c in known.by_id.items():  # ids no scene shows: the dataset's own list
        if cid not in ids and c.name not in ids.values():
            ids[cid] = c.name
            notes.append(f"{c.name}: in no meta.txt read; id {cid} from HouseCat6D's class list")
    dup = [n for n, k in Counter(ids.values()).items() if k > 1]
    if dup or sorted(ids) != list(range(1, len(ids) + 1)):
        raise ValueError(f"{root}: class ids {sorted(ids)} of {sorted(set(ids.values()))} are not 1..N with one "
                         f"name each (repeated: {dup})")
    cats, taken = [], set()
    for cid in sorted(ids):
        cname = _folder_name(ids[cid], taken)
        c = known.by_name.get(cname)
        if c is None:
            notes.append(f"{cname}: not a HouseCat6D category nocsforge knows: no symmetry")
            cats.append({"name": cname, "id": cid})
        else:
            cats.append({**c.model_dump(mode="json"), "id": cid})
    desc = f"imported from {root.name} ({len(metas)} scene meta.txt files, HouseCat6D)"
    return category_set_from_dict({"name": name, "description": desc, "categories": cats}, str(root)), notes


IMPORTERS = {"omni6dpose": from_omni6dpose, "housecat6d": from_housecat6d}


# ----------------------------------------------------------------------------- CLI

def describe(cats: CategorySet) -> str:
    """One line per category: id, name, synset, symmetry (and the group's size), size range."""
    lines = [f"category set {cats.name!r}: {cats.n_classes} categories" + (f" ({cats.description})"
                                                                         if cats.description else "")]
    for c in cats.categories:
        s = c.symmetry
        continuous, elements = s.group(True)
        sym = s.kind + (f" n={s.n}" if s.n else "") + (f" (+{len(elements) - 1} discrete)" if continuous
                                                       and len(elements) > 1 else "")
        if s.kind == "discrete" or s.kind == "nfold_y":
            sym += f" ({len(elements)} rotations)"
        if s.kind == "mug_rule":
            sym += f" ({s.part})"
        lo, hi = c.diagonal_range_m
        lines.append(f"  {c.id:>3} {c.name:<16} {c.file_synset}  {sym:<34} {lo:.2f}-{hi:.2f} m  {c.orientation_rule}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = sub.add_parser("show", help="print a category set: ids, names, symmetries")
    show.add_argument("set", help="a built-in set (nocs, housecat6d, boxes) or a YAML file")
    imp = sub.add_parser("import", help="a category set from a dataset's own files")
    imp.add_argument("format", choices=sorted(IMPORTERS))
    imp.add_argument("source", help="omni6dpose: Meta/obj_meta.json; housecat6d: the dataset root")
    imp.add_argument("--out", required=True, help="the set's YAML file (not overwritten)")
    imp.add_argument("--name", default=None, help="the set's name (default: the format's)")


def run(args: argparse.Namespace) -> int:
    try:
        if args.action == "show":
            print(describe(load_category_set(args.set)))
            return 0
        out = Path(args.out)
        if out.exists():
            raise ValueError(f"--out {out}: exists; nocsforge does not overwrite it (choose a new file)")
        cats, notes = IMPORTERS[args.format](args.source, **({"name": args.name} if args.name else {}))
    except (ConfigError, ValueError, FileNotFoundError, OSError) as e:
        print(f"nocsforge categories: error: {e}", file=sys.stderr)
        return 2
    from nocsforge_core.files import atomic_write_text

    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, cats.to_yaml())
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    print(describe(cats))
    print(f"wrote {out}")
    return 0
