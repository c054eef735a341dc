"""Category shape priors from the training split's object models, cached.

A prior is a (P, 3) float32 point set in the NOCS frame (+y up, front -z, tight box centred,
unit diagonal, so inside [-0.5, 0.5]^3) for each of the six categories, built from the object
models of the training instances (``DatasetIndex.model_points``: P points on each model's
surface, seeded by the model id). Kinds (``data.prior.kind`` of a training config):

- ``mean_embedding``: SPD's prior (Tian et al., ECCV 2020): a point autoencoder
  (:mod:`training.priors.autoencoder`) trained on all the training models, then the decoded
  mean code of each category's models.
- ``medoid``: the category's model whose summed Chamfer distance to the others is smallest
  (SGPA's "nearest-neighbour instance" ablation, Chen & Dou, ICCV 2021).
- ``random``: one of the category's models, drawn with ``seed`` (SGPA's "random instance").

A category without training models gets a sphere of radius 0.3 (seeded points) and
``present`` False in the metadata. The table is saved as an ``.npz`` (no pickled objects:
read with ``np.load(..., allow_pickle=False)``): ``priors`` (6, P, 3) float32 in category
order (bottle .. mug, id 1..6), ``present`` (6,) bool, ``n_models`` (6,) int, ``chosen`` (6,)
str (the model picked; "" for mean_embedding), ``categories`` (6,) str, ``kind``, ``points``,
``seed``, ``key`` (the content key), ``ae_loss`` (per-epoch Chamfer of the autoencoder, empty
for the other kinds). Cached under ``CACHE/priors/<key>.npz``, the key made of the config and
the model points' bytes, written atomically.
"""
from __future__ import annotations

import io
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import Field

from nocsforge_core.config import StrictModel
from nocsforge_core.categories import NOCS, CategorySet
from nocsforge_core.files import atomic_write_bytes, content_key
from nocsforge_core.seeds import make_rng
from training.priors.autoencoder import chamfer, train_autoencoder

PRIOR_KINDS = ("mean_embedding", "medoid", "random")
PRIOR_VERSION = 1
MISSING_RADIUS = 0.3  # the sphere standing in for a category with no training model


class AutoencoderConfig(StrictModel):
    """The point autoencoder of ``mean_embedding`` (SPD: 512-d code, 1024 points)."""

    code_dim: int = Field(512, ge=2)
    epochs: int = Field(200, ge=1)
    lr: float = Field(1e-3, gt=0)
    batch_size: int = Field(32, ge=1)
    width: int = Field(1, ge=1, description="divides SPD's layer widths (1 = SPD's)")
    seed: int = Field(0, ge=0)


class PriorConfig(StrictModel):
    """``data.prior`` of a training config."""

    kind: Literal["mean_embedding", "medoid", "random"] = "mean_embedding"
    points: int = Field(1024, ge=16, description="P: points per prior")
    seed: int = Field(0, ge=0, description="random: which model is drawn")
    autoencoder: AutoencoderConfig = Field(default_factory=AutoencoderConfig)


def categories_of(datasets) -> CategorySet:
    """The category set of a MixedDataset (or of the first of a list of InstanceDatasets)."""
    cats = getattr(datasets, "categories", None)
    if cats is None:
        first = next(iter(getattr(datasets, "datasets", datasets)), None)
        cats = getattr(getattr(first, "index", None), "categories", NOCS)
    return cats


def collect_models(datasets, n_points: int) -> dict[int, list[tuple[str, np.ndarray]]]:
    """cls_id -> sorted [(name, (n_points, 3) float32 NOCS points)] of the distinct object
    models of the instances of ``datasets`` (InstanceDataset objects, or a MixedDataset), one
    entry per category of their set."""
    out: dict[int, dict[str, np.ndarray]] = {c.cls_id: {} for c in categories_of(datasets).categories}
    for ds in getattr(datasets, "datasets", datasets):
        for cls_id, model_id in ds.model_table():
            name = f"{ds.index.root}:{model_id}"
            if name not in out[cls_id]:
                out[cls_id][name] = np.asarray(ds.index.model_points(model_id, n_points), np.float32)
    return {c: sorted(v.items()) for c, v in out.items()}


def _sphere(n: int, seed: int) -> np.ndarray:
    v = make_rng(seed, 7).normal(size=(n, 3))
    return (MISSING_RADIUS * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)


@torch.no_grad()
def medoid_index(points: np.ndarray, chunk: int = 16) -> int:
    """Index of the set in ``points`` (K, P, 3) whose summed Chamfer distance to the others is
    smallest (ties: the first)."""
    pts = torch.as_tensor(np.asarray(points, np.float32))
    k = len(pts)
    dist = torch.zeros(k, k, dtype=torch.float64)
    for i in range(k):
        for a in range(0, k, chunk):
            b = min(k, a + chunk)
            dist[i, a:b] = chamfer(pts[i].expand(b - a, -1, -1), pts[a:b]).double()
    return int(torch.argmin(dist.sum(1)))


def build_priors(models: dict[int, list[tuple[str, np.ndarray]]], cfg: PriorConfig,
                 categories: CategorySet = NOCS, progress: bool = False) -> dict:
    """The prior table and metadata (the ``.npz`` fields of the module docstring), one row per
    category of ``categories`` (row ``cls_id - 1``); ``progress``: a bar over the autoencoder's
    epochs."""
    CATEGORIES = categories.categories
    P = cfg.points
    priors = np.zeros((len(CATEGORIES), P, 3), np.float32)
    present = np.zeros(len(CATEGORIES), bool)
    counts = np.zeros(len(CATEGORIES), np.int64)
    chosen = [""] * len(CATEGORIES)
    ae_loss: list[float] = []
    if cfg.kind == "mean_embedding" and any(models.values()):
        allpts = np.stack([p for c in CATEGORIES for _, p in models[c.cls_id]])
        a = cfg.autoencoder
        net, ae_loss = train_autoencoder(allpts, code_dim=a.code_dim, n_points=P, epochs=a.epochs, lr=a.lr,
                                         batch_size=a.batch_size, seed=a.seed, width=a.width, progress=progress)
    for j, c in enumerate(CATEGORIES):
        items = models.get(c.cls_id, [])
        counts[j] = len(items)
        if not items:
            priors[j] = _sphere(P, j)
            continue
        present[j] = True
        stack = np.stack([p for _, p in items])
        if cfg.kind == "medoid":
            k = medoid_index(stack)
        elif cfg.kind == "random":
            k = int(make_rng(cfg.seed, c.cls_id).integers(len(items)))
        else:
            with torch.no_grad():
                code = net.encode(torch.as_tensor(stack)).mean(dim=0, keepdim=True)
                priors[j] = net.decode(code)[0].numpy()
            continue
        priors[j], chosen[j] = stack[k], items[k][0]
    return {"priors": priors, "present": present, "n_models": counts, "chosen": np.array(chosen),
            "categories": np.array([c.name for c in CATEGORIES]), "kind": np.array(cfg.kind),
            "points": np.array(P), "seed": np.array(cfg.seed), "ae_loss": np.array(ae_loss, np.float64)}


def prior_key(models: dict[int, list[tuple[str, np.ndarray]]], cfg: PriorConfig,
              categories: CategorySet = NOCS) -> str:
    """Content key of a prior: its config, its category set (other than NOCS) and the bytes of
    every model's points."""
    parts = [(c, name, np.ascontiguousarray(p).tobytes()) for c in sorted(models) for name, p in models[c]]
    extra = [] if categories == NOCS else [categories.digest]
    return content_key("prior", PRIOR_VERSION, cfg.model_dump(mode="json"), *extra,
                       *[x for c, name, blob in parts for x in (c, name, blob)])


def save_priors(path: str | Path, table: dict) -> Path:
    """Write a prior table as an ``.npz`` atomically."""
    buf = io.BytesIO()
    np.savez(buf, **table)
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)


def load_priors(path: str | Path, categories: CategorySet = NOCS) -> dict:
    """Read a prior ``.npz`` (no pickled objects) of ``categories``; a ValueError names a
    malformed file."""
    with np.load(Path(path), allow_pickle=False) as z:
        table = {k: z[k] for k in z.files}
    pri = table.get("priors")
    n = categories.n_classes
    if pri is None or pri.ndim != 3 or pri.shape[0] != n or pri.shape[2] != 3:
        raise ValueError(f"{path}: expected 'priors' of shape ({n}, P, 3) (category set {categories.name!r}), "
                         f"got {None if pri is None else pri.shape}")
    return table


def cached_priors(datasets, cfg: PriorConfig, cache_dir: str | Path | None, progress: bool = False) -> dict:
    """The prior table of ``datasets``' training models, read from ``cache_dir/priors`` when
    built before with the same config and models, else built (and saved there)."""
    models = collect_models(datasets, cfg.points)
    cats = categories_of(datasets)
    if cache_dir is None:
        return {**build_priors(models, cfg, cats, progress), "key": np.array(prior_key(models, cfg, cats))}
    key = prior_key(models, cfg, cats)
    path = Path(cache_dir) / "priors" / f"{key}.npz"
    if path.is_file():
        return load_priors(path, cats)
    table = {**build_priors(models, cfg, cats, progress), "key": np.array(key)}
    save_priors(path, table)
    return table
