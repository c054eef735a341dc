"""Torch datasets of instances: one :class:`InstanceDataset` per source, a
:class:`MixedDataset` mixing sources by weight, a seeded weighted sampler and :func:`collate`.

Caching: extracting instances (decoding PNGs, recovering poses, back-projecting) happens once
per frame and parameters. Frames are grouped in shards of ``frames_per_shard``; with
``cache_dir`` a shard is a folder ``cache_dir/shards/<key>/`` of ``.npy`` files (keyed by its
frames' files -- path, mtime, size -- and the extraction parameters; built under a temporary
name and renamed, so it is complete or absent) read back as memory maps, so a sample reads
only its own rows and a changed frame rebuilds only its shard. A summary per dataset,
``cache_dir/indexes/<key>.json``, lets a second run -- an augmentation audit trains many
variants on the same data -- open in the time it takes to stat the files. Without
``cache_dir`` the shards are kept in memory. Each instance keeps at most
``max_cached_points`` pixels (~28 B each), a seeded subset.

Extra sample keys on request: ``K`` (3, 3) float32, the source's OpenCV intrinsics
(``with_intrinsics``); ``prior`` (P, 3) float32, the NOCS-frame shape prior of the instance's
category, once a table is set (``set_prior``, :mod:`training.priors`); the RGB keys of
:mod:`nocsforge_readers.instances` (``with_rgb``).

Points are re-drawn per (seed, source, epoch, index): call ``dataset.set_epoch(e)`` before
each epoch (DataLoader workers see it when they are started per epoch, the default).
"""
from __future__ import annotations

import bisect
import json
import logging
import multiprocessing as mp
from collections import Counter, OrderedDict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import ConcatDataset, Dataset, WeightedRandomSampler

from augment.pipeline import AugmentBlock
from nocsforge_core.categories import NOCS
from nocsforge_core.files import atomic_write_bytes, content_key, file_stamp
from nocsforge_core.seeds import make_rng, torch_seed32
from training.data_config import SourceConfig
from nocsforge_readers.instances import MAX_BOX_HEIGHT, MAX_BOX_WIDTH, MIN_PIXELS, make_sample, packed_instance, unpack_frame
from nocsforge_readers import CACHE_VERSION, DatasetIndex, open_dataset
from training.instance_shards import extract_shard, read_shard

__all__ = ["SourceConfig", "InstanceDataset", "MixedDataset", "MixSamplerFactory", "MixSampler", "build_dataset",
           "collate", "to_device", "format_stats"]

log = logging.getLogger(__name__)
FRAMES_PER_SHARD = 64
_OPEN_SHARDS = 16  # shards kept open (memory-mapped) per process


class InstanceDataset(Dataset):
    """The kept instances of one :class:`~nocsforge_readers.DatasetIndex`.

    ``ds[i]`` -> a sample dict (numpy, the instance contract; see :mod:`nocsforge_readers.instances`)
    with ``n_points`` points drawn by ``np.random.default_rng([seed, stream, epoch, i])``.
    ``ds.stats()`` -> frames and instances kept and dropped, by reason. ``ds.items`` (len, 2)
    (frame position, instance slot in the frame) of each item; ``ds.cls_ids`` (len,) int64;
    ``ds.labels()`` the labels of all items as arrays (no point access).
    ``max_cached_points``: pixels kept per instance (seeded subset; None = all).
    """

    def __init__(self, index: DatasetIndex, *, n_points: int = 1024, n_model_points: int = 1024, seed: int = 0,
                 stream: int = 0, cache_dir=None, with_rgb: bool = False, crop_size: int = 192,
                 min_pixels: int = MIN_PIXELS, max_cached_points: int | None = 4096,
                 frames_per_shard: int = FRAMES_PER_SHARD, workers: int = 0, progress: bool = False,
                 name: str | None = None, depth_augment: AugmentBlock | list | None = None,
                 with_intrinsics: bool = False):
        if n_points < 1 or n_model_points < 0 or seed < 0 or stream < 0 or frames_per_shard < 1:
            raise ValueError(f"need n_points >= 1, n_model_points >= 0, seed >= 0, stream >= 0, frames_per_shard "
                             f">= 1; got {n_points}, {n_model_points}, {seed}, {stream}, {frames_per_shard}")
        self.index = index
        self.n_points, self.n_model_points = int(n_points), int(n_model_points)
        self.seed, self.stream, self.epoch = int(seed), int(stream), 0
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.frames_per_shard = int(frames_per_shard)
        self.name = name or f"{index.layout}:{index.root}:{index.split}"
        self.with_intrinsics = bool(with_intrinsics)
        self.prior_table: np.ndarray | None = None  # (n_classes, P, 3) float32, row cls_id - 1
        self._own_rule = getattr(index, "categories", NOCS) != NOCS
        # Stored pixels per instance: at least n_points, so that no draw repeats needlessly.
        cap = None if max_cached_points is None else max(int(max_cached_points), self.n_points)
        self.params = {"min_pixels": int(min_pixels), "max_box_width": MAX_BOX_WIDTH, "max_box_height": MAX_BOX_HEIGHT,
                       "with_rgb": bool(with_rgb), "crop_size": int(crop_size), "max_points": cap}
        # Depth steps on each frame before extraction, built once here (a SourceConfig's block
        # comes built); the entries as written join the cache key, only when set, so the cache
        # keys of plain sources stay as they were.
        self.depth_pipeline = None
        if depth_augment:
            if not isinstance(depth_augment, AugmentBlock):
                depth_augment = AugmentBlock(depth_augment, "depth_augment")
            self.params["depth_augment"] = list(depth_augment)
            self.depth_pipeline = depth_augment.pipeline
        self._mem: dict[int, tuple[dict, dict]] = {}
        # The shards open (memory-mapped) in this process, least recently used first, at most
        # _OPEN_SHARDS. Not functools.lru_cache: it would be shared by every dataset of the
        # process, keep the datasets alive, and be copied into DataLoader workers, while this
        # one is per dataset and dropped on pickling (__getstate__).
        self._open: OrderedDict[int, tuple[dict, dict]] = OrderedDict()
        self._scan(workers, progress)

    # -- building the item list ---------------------------------------------------------
    def _frame_key(self, i: int) -> list:
        return [self.index.frame_ids[i], file_stamp(*self.index.frame_files(i))]

    def _shard_dir(self, s: int) -> Path:
        return self.cache_dir / "shards" / self._shard_keys[s]

    def _scan(self, workers: int, progress: bool) -> None:
        ix, per = self.index, self.frames_per_shard
        self._ranges = [(a, min(a + per, len(ix))) for a in range(0, len(ix), per)]
        n = len(self._ranges)
        heads: list[dict | None] = [None] * n
        summary_path = None
        if self.cache_dir is not None:
            keys = [self._frame_key(i) for i in range(len(ix))]
            self._shard_keys = [content_key("shard", CACHE_VERSION, ix.layout, ix.depth, self.params, keys[a:b])
                                for a, b in self._ranges]
            summary_path = self.cache_dir / "indexes" / f"{content_key('index', CACHE_VERSION, self._shard_keys)}.json"
            if summary_path.is_file():
                heads = json.loads(summary_path.read_text())["shards"]
            else:
                for s in range(n):
                    if (self._shard_dir(s) / "header.json").is_file():
                        heads[s] = _summary(json.loads((self._shard_dir(s) / "header.json").read_text()))
        todo = [s for s in range(n) if heads[s] is None]
        jobs = [(ix, self._ranges[s], self.params, self._shard_dir(s) if self.cache_dir is not None else None,
                 self.depth_pipeline) for s in todo]
        if workers > 1 and len(jobs) > 1:
            with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("spawn")) as ex:
                results = list(_progress(ex.map(extract_shard, jobs), len(jobs), progress, self.name))
        else:
            results = [extract_shard(j) for j in _progress(jobs, len(jobs), progress, self.name)]
        for s, (arrays, header) in zip(todo, results):
            if arrays is not None:
                self._mem[s] = (arrays, header)
            heads[s] = _summary(header)
        if summary_path is not None and (todo or not summary_path.is_file()):
            atomic_write_bytes(summary_path, json.dumps({"name": self.name, "shards": heads}).encode())
        self._heads = heads
        # item -> (shard, instance row) and (frame position, slot in its frame)
        rows = [(s, f["first"] + j) for s, h in enumerate(heads) for f in h["frames"] for j in range(f["n"])]
        items = [(self._ranges[s][0] + slot, j) for s, h in enumerate(heads)
                 for slot, f in enumerate(h["frames"]) for j in range(f["n"])]
        self._rows = np.array(rows, np.int64).reshape(-1, 2)
        self.items = np.array(items, np.int64).reshape(-1, 2)
        self.cls_ids = np.array([c for h in heads for c in h["cls_ids"]], dtype=np.int64)

    # -- access -------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._rows)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_open"] = OrderedDict()  # DataLoader workers re-open shards, not copy memory maps
        return state

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def set_prior(self, table: np.ndarray | None) -> None:
        """Give every sample ``prior`` = ``table[cls_id - 1]`` ((6, P, 3) NOCS points), or none."""
        self.prior_table = None if table is None else np.asarray(table, np.float32)

    def model_table(self) -> list[tuple[int, str]]:
        """Sorted distinct (cls_id, model_id) of the kept instances."""
        seen = set()
        for s in range(len(self._ranges)):
            _, header = self._shard(s)
            seen.update(zip(header["cls_ids"], header["model_ids"]))
        return sorted((int(c), str(m)) for c, m in seen)

    def _shard(self, s: int) -> tuple[dict, dict]:
        if s in self._mem:
            return self._mem[s]
        if s in self._open:
            self._open.move_to_end(s)
            return self._open[s]
        path = self._shard_dir(s)
        if not (path / "header.json").is_file():  # removed since the scan: rebuild it
            extract_shard((self.index, self._ranges[s], self.params, path, self.depth_pipeline))
        self._open[s] = read_shard(path)
        if len(self._open) > _OPEN_SHARDS:
            self._open.popitem(last=False)
        return self._open[s]

    def frame_instances(self, f: int):
        """The extracted :class:`~nocsforge_readers.instances.FrameInstances` of frame position ``f``."""
        s = int(f) // self.frames_per_shard
        arrays, header = self._shard(s)
        return unpack_frame(arrays, header, int(f) - self._ranges[s][0])

    def labels(self) -> dict[str, np.ndarray]:
        """Labels of every item, in item order: cls_id (K,), handle_visible (K,), R (K, 3, 3),
        t (K, 3), size (K, 3) metres -- read from the small per-shard arrays."""
        parts = {"cls_id": [], "handle_visible": [], "R": [], "t": [], "size": []}
        for s in range(len(self._ranges)):
            arrays, header = self._shard(s)
            ids, pose = np.asarray(arrays["ids"]), np.asarray(arrays["pose"])
            parts["cls_id"].append(ids[:, 1])
            parts["handle_visible"].append(ids[:, 2].astype(bool))
            parts["R"].append(pose[:, :9].reshape(-1, 3, 3))
            parts["t"].append(pose[:, 9:12])
            parts["size"].append(pose[:, 12:13] * pose[:, 13:16])
        return {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in parts.items()}

    def __getitem__(self, i: int) -> dict:
        if i < 0:
            i += len(self._rows)
        if not 0 <= i < len(self._rows):
            raise IndexError(f"index {i} out of range for {len(self._rows)} instances of {self.name}")
        s, k = (int(v) for v in self._rows[i])
        arrays, header = self._shard(s)
        inst = packed_instance(arrays, header, k)
        frame_id = header["frames"][int(arrays["frame_of"][k])]["frame_id"]
        rng = make_rng(self.seed, self.stream, self.epoch, i)
        mp_ = self.index.model_points(inst.label.model_id, self.n_model_points) if self.n_model_points else None
        sample = make_sample(inst, frame_id, self.n_points, rng, mp_)
        if self.with_intrinsics:
            sample["K"] = np.asarray(self.index.K, np.float32)
        if self.prior_table is not None:
            sample["prior"] = self.prior_table[int(inst.label.cls_id) - 1]
        if self._own_rule:  # another set's symmetry rule, for the augment steps (their `symmetric` key)
            sample["symmetric"] = bool(self.index.categories.is_symmetric(int(inst.label.cls_id),
                                                                          sample.get("handle_visible", True)))
        return sample

    def stats(self) -> dict:
        """Counts: frames listed / kept / dropped by reason (``missing_files``, ``broken_box``,
        ``no_instances``) and category instances labelled / kept / dropped by reason."""
        frames = [f for h in self._heads for f in h["frames"]]
        fdrop = Counter({"missing_files": len(self.index.missing)})
        idrop = Counter()
        for f in frames:
            if f["frame_dropped"]:
                fdrop[f["frame_dropped"]] += 1
            if f["frame_dropped"] == "broken_box":
                idrop["in_dropped_frame"] += f["n_labelled"]
            idrop.update(f["dropped"])
        return {"name": self.name,
                "frames": {"listed": len(frames) + len(self.index.missing), "kept": sum(1 for f in frames if f["n"]),
                           "dropped": dict(sorted((k, v) for k, v in fdrop.items() if v))},
                "instances": {"labelled": sum(f["n_labelled"] for f in frames), "kept": len(self._rows),
                              "dropped": dict(sorted((k, v) for k, v in idrop.items() if v))}}


def _summary(header: dict) -> dict:
    """What the scan keeps of a shard: per-frame summaries and the class of each instance."""
    return {"frames": header["frames"], "cls_ids": header["cls_ids"]}


def _progress(it, total: int, on: bool, name: str):
    if not on or total == 0:
        return it
    from tqdm import tqdm

    return tqdm(it, total=total, desc=f"extracting {name}", unit="frame")


def format_stats(st: dict) -> str:
    """One line per dataset stats dict (as from :meth:`InstanceDataset.stats`)."""
    fr, ins = st["frames"], st["instances"]
    return (f"{st['name']}: frames {fr['kept']}/{fr['listed']} kept (dropped {fr['dropped'] or 'none'}); "
            f"instances {ins['kept']}/{ins['labelled']} kept (dropped {ins['dropped'] or 'none'})")


class MixedDataset(ConcatDataset):
    """Instance datasets of several sources, concatenated; ``weights[k]`` is source k's share
    of the draws of :class:`MixSampler` (each item of source k weighs ``w_k / len_k``)."""

    def __init__(self, datasets: list[InstanceDataset], weights: list[float]):
        super().__init__(datasets)
        self.weights = [float(w) for w in weights]
        sets = [d.index.categories for d in datasets]
        bad = [d.name for d, s in zip(datasets, sets) if s != sets[0]]
        if bad:
            raise ValueError(f"the sources hold different category sets ({datasets[0].name}: {sets[0].name!r}, "
                             f"{bad[0]}: another); train on sources of one set (their categories.yaml)")
        self.categories = sets[0]  # what the class ids mean: the sources' set

    def source_of(self, i: int) -> int:
        return bisect.bisect_right(self.cumulative_sizes, i)

    def sample_weights(self) -> torch.Tensor:
        total = sum(self.weights)
        parts = [torch.full((len(d),), w / (total * len(d)), dtype=torch.float64)
                 for d, w in zip(self.datasets, self.weights)]
        return torch.cat(parts)

    def set_epoch(self, epoch: int) -> None:
        for d in self.datasets:
            d.set_epoch(epoch)

    def set_prior(self, table) -> None:
        for d in self.datasets:
            d.set_prior(table)

    def stats(self) -> dict:
        per = [dict(d.stats(), weight=w) for d, w in zip(self.datasets, self.weights)]
        return {"sources": per, "instances": sum(p["instances"]["kept"] for p in per)}


class MixSampler(WeightedRandomSampler):
    """Draws ``num_samples`` item indices with replacement in proportion to ``weights``, from
    a generator seeded by (seed, epoch). With ``world_size > 1`` every rank draws the same
    ``num_samples * world_size`` sequence and keeps every ``world_size``-th from ``rank``, so
    ranks are disjoint and the union follows the weights."""

    def __init__(self, weights: torch.Tensor, num_samples: int, seed: int, epoch: int = 0,
                 rank: int = 0, world_size: int = 1):
        g = torch.Generator()
        g.manual_seed(torch_seed32(seed, epoch))
        super().__init__(weights, num_samples, replacement=True, generator=g)
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} not in [0, {world_size})")
        self.rank, self.world_size = rank, world_size

    def __iter__(self):
        draws = torch.multinomial(self.weights, self.num_samples * self.world_size, True, generator=self.generator)
        yield from draws[self.rank :: self.world_size].tolist()


class MixSamplerFactory:
    """``factory(num_samples=None, epoch=0, rank=0, world_size=1)`` -> :class:`MixSampler`
    (a ``WeightedRandomSampler``); ``factory.weights`` (len,) float64 per-item weights."""

    def __init__(self, weights: torch.Tensor, seed: int):
        self.weights, self.seed = weights, int(seed)

    def __call__(self, num_samples: int | None = None, epoch: int = 0, rank: int = 0,
                 world_size: int = 1) -> MixSampler:
        n = len(self.weights) // world_size if num_samples is None else int(num_samples)
        return MixSampler(self.weights, max(n, 1), self.seed, epoch, rank, world_size)


def build_dataset(sources, n_points: int = 1024, seed: int = 0, cache_dir=None, with_rgb: bool = False, *,
                  n_model_points: int = 1024, crop_size: int = 192, min_pixels: int = MIN_PIXELS,
                  max_cached_points: int | None = 4096, workers: int = 0, progress: bool = False,
                  with_intrinsics: bool = False) -> tuple[MixedDataset, MixSamplerFactory]:
    """Open every source (``SourceConfig`` or a dict of its fields), extract its instances
    and mix them: returns the dataset and a sampler factory drawing sources in the ratio of
    their weights. Logs each source's kept / dropped counts."""
    cfgs = [s if isinstance(s, SourceConfig) else SourceConfig.model_validate(s) for s in sources]
    if not cfgs:
        raise ValueError("build_dataset needs at least one source")
    datasets = []
    for k, src in enumerate(cfgs):
        index = open_dataset(src.root, src.layout, src.split, depth=src.depth, cache_dir=cache_dir,
                             max_frames=src.max_frames)
        ds = InstanceDataset(index, n_points=n_points, n_model_points=n_model_points, seed=seed, stream=k,
                             cache_dir=cache_dir, with_rgb=with_rgb, crop_size=crop_size, min_pixels=min_pixels,
                             max_cached_points=max_cached_points, workers=workers, progress=progress,
                             name=f"{index.layout}:{src.root}:{src.split}", depth_augment=src.depth_augment,
                             with_intrinsics=with_intrinsics)
        log.info("%s", format_stats(ds.stats()))
        if len(ds) == 0:
            raise ValueError(f"source {k} ({src.root}, split {src.split!r}) has no usable instances: "
                             f"{format_stats(ds.stats())}")
        datasets.append(ds)
    mixed = MixedDataset(datasets, [c.weight for c in cfgs])
    return mixed, MixSamplerFactory(mixed.sample_weights(), seed)


def collate(samples: list[dict]) -> dict:
    """Stack samples into a batch: arrays -> torch tensors (B, ...); ints -> int64 (B,);
    strings stay lists. Every sample must hold the same keys and shapes."""
    if not samples:
        raise ValueError("collate needs at least one sample")
    keys = set(samples[0])
    batch = {}
    for n, s in enumerate(samples):
        if set(s) != keys:
            raise ValueError(f"collate: sample {n} has keys {sorted(s)}, expected {sorted(keys)} as sample 0")
    for k in samples[0]:
        vals = [s[k] for s in samples]
        v0 = vals[0]
        if isinstance(v0, str):
            batch[k] = vals
        elif isinstance(v0, (bool, np.bool_)):
            batch[k] = torch.tensor([bool(v) for v in vals])
        elif isinstance(v0, (int, np.integer)):
            batch[k] = torch.tensor([int(v) for v in vals], dtype=torch.int64)
        elif isinstance(v0, (np.ndarray, torch.Tensor, float, np.floating)):
            arrs = [np.asarray(v) for v in vals]
            for n, a in enumerate(arrs):
                if a.shape != arrs[0].shape or a.dtype != arrs[0].dtype:
                    raise ValueError(f"collate: key {k!r} is {a.dtype}{a.shape} in sample {n}, expected "
                                     f"{arrs[0].dtype}{arrs[0].shape} as in sample 0")
            batch[k] = torch.from_numpy(np.stack(arrs))
        else:
            batch[k] = vals  # other bookkeeping passes through as a list
    return batch


def to_device(batch: dict, device, non_blocking: bool = False) -> dict:
    """Move a batch's tensors to ``device`` (lists pass through)."""
    return {k: v.to(device, non_blocking=non_blocking) if isinstance(v, torch.Tensor) else v
            for k, v in batch.items()}
