"""What everything that runs a trained model shares (training, ``nocsforge predict``, the
studies, ``nocsforge gap``): the device, loading a checkpoint, and the conversion of metric
predictions to the NOCS results format; plus the labels of a dataset as arrays (the size
prior of a training run, the trivial predictor's fit)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from pydantic import ValidationError

from nocsforge_core.category_set import category_set_from_dict
from nocsforge_core.errors import ConfigError, format_validation_error
from nocsforge_core.geometry import make_RT, umeyama
from training.boxes import box_apparent_size
from training.models import MODELS, PoseModel, build_model


def resolve_device(name: str) -> torch.device:
    """``auto`` -> cuda when available, else cpu; ``cuda`` without a GPU is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: 'cuda' was asked for but torch sees no CUDA device")
    return torch.device(name)


def read_checkpoint(path: str | Path) -> dict:
    """The state dict of a training checkpoint, loaded with ``weights_only=True``: tensors,
    plain containers, strings and numbers only (a checkpoint is a file people download; a
    full unpickling would run whatever code it names). ValueError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - torch raises UnpicklingError, RuntimeError, EOFError, ...
        first = " ".join(str(err).split())[:300]
        raise ValueError(f"{path}: not a loadable nocsforge checkpoint (refused or unreadable: "
                         f"{type(err).__name__}: {first})") from None
    if not isinstance(state, dict):
        raise ValueError(f"{path}: not a nocsforge training checkpoint (a {type(state).__name__}, expected a dict)")
    return state


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A training checkpoint read once: its model (eval mode, on the device it was loaded to),
    the training config it was trained with (the plain mapping saved in the file) and the
    (6, P, 3) NOCS-frame category priors it trained with (None: no prior)."""

    path: Path
    model: PoseModel
    config: dict
    prior: np.ndarray | None

    @property
    def n_points(self) -> int:
        """Points per instance the model was trained with (``data.n_points``)."""
        return int(self.config["data"]["n_points"])

    @property
    def crop_size(self) -> int:
        """Side in pixels of the RGB crop the model was trained with (``data.crop_size``)."""
        return int(self.config.get("data", {}).get("crop_size", 192))


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu",
                    params_override: dict | None = None) -> LoadedCheckpoint:
    """The model, training config and prior of a training checkpoint, from one read of the file
    (:func:`read_checkpoint`); a one-line ValueError naming the file when it is no nocsforge
    checkpoint, names an unknown model (or another one than its config), or holds weights that
    do not fit the model its ``model_params`` build. ``params_override``: model parameters
    replaced before the model is built (``nocsforge predict --model-param``), e.g. a test-time
    setting such as GSNet's ``refine_iters``; one that changes the weights' shapes is refused
    by the weight check, naming the first weight."""
    path = Path(path)
    state = read_checkpoint(path)
    for key in ("model", "model_name", "model_params", "config"):
        if key not in state:
            raise ValueError(f"{path}: not a nocsforge training checkpoint (no {key!r})")
    name, params = state["model_name"], state["model_params"]
    if not isinstance(name, str) or name not in MODELS:
        raise ValueError(f"{path}: the checkpoint names the model {name!r}; expected one of {sorted(MODELS)}")
    cfg_model = state["config"].get("model") if isinstance(state["config"], dict) else None
    named = cfg_model.get("name") if isinstance(cfg_model, dict) else None
    if named is not None and named != name:
        raise ValueError(f"{path}: the checkpoint's config names the model {named!r} but its weights are of "
                         f"{name!r}; expected the two to agree")
    if params is not None and not isinstance(params, dict):
        raise ValueError(f"{path}: model_params is a {type(params).__name__}; expected a mapping of the "
                         f"{name!r} model's parameters")
    if params_override:
        params = {**(params or {}), **params_override}
    cats = state.get("categories")  # absent: a checkpoint of the six NOCS categories
    try:
        categories = None if cats is None else category_set_from_dict(cats, f"{path} [categories]")
        model = build_model(name, params, categories)
    except ValidationError as err:
        raise ValueError(f"{path}: model_params do not fit the {name!r} model: "
                         f"{format_validation_error(err, None, 'model_params.', style='inline')}") from None
    _check_weights(path, name, model, state["model"])
    model.load_state_dict(state["model"])
    prior = state.get("prior")
    return LoadedCheckpoint(path, model.to(device).eval(), state["config"], None if prior is None else prior.numpy())


def _check_weights(path: Path, name: str, model: PoseModel, weights) -> None:
    """Refuse, in one line naming the first bad key, weights that ``load_state_dict`` would
    reject with a multi-line traceback: missing or unexpected keys, a non-tensor, a wrong shape."""
    if not isinstance(weights, dict):
        raise ValueError(f"{path}: the checkpoint's 'model' is a {type(weights).__name__}; expected the "
                         f"{name!r} model's state dict")
    expected = model.state_dict()
    fit = f"the {name!r} model built from the checkpoint's model_params"
    for label, keys in (("lack", [k for k in expected if k not in weights]),
                        ("have an unexpected", [k for k in weights if k not in expected])):
        if keys:
            more = f" (and {len(keys) - 1} more)" if len(keys) > 1 else ""
            raise ValueError(f"{path}: the weights {label} key {keys[0]!r}{more} for {fit}")
    for key, want in expected.items():
        got = weights[key]
        if not torch.is_tensor(got):
            raise ValueError(f"{path}: weight {key!r} is a {type(got).__name__}; expected a tensor of shape "
                             f"{tuple(want.shape)}")
        if got.shape != want.shape:
            raise ValueError(f"{path}: weight {key!r} has shape {tuple(got.shape)}; {fit} expects "
                             f"{tuple(want.shape)}")


def nocs_poses(R, t, size) -> tuple[np.ndarray, np.ndarray]:
    """NOCS-format poses of metric predictions or labels: R (B, 3, 3), t (B, 3) m, size (B, 3)
    m (numpy or torch) -> (RTs (B, 4, 4) with s = ||size|| folded in, scales (B, 3) NOCS
    extents size / ||size||)."""
    R, t, size = (np.asarray(x.detach().cpu() if torch.is_tensor(x) else x, np.float64) for x in (R, t, size))
    s = np.linalg.norm(size, axis=1)
    RTs = np.stack([make_RT(R[k], t[k], s[k]) for k in range(len(s))]) if len(s) else np.zeros((0, 4, 4))
    return RTs, size / s[:, None]


def fit_poses_to_nocs(nocs: np.ndarray, points: np.ndarray, R: np.ndarray, t: np.ndarray, size: np.ndarray) -> None:
    """``--pose-source nocs``: replace, in place, each instance's R (K, 3, 3) and t (K, 3) by the
    Umeyama fit of its predicted NOCS coordinates (K, N, 3) to its points (K, N, 3), and scale
    its size (K, 3) to the fitted scale (keeping the size head's aspect ratio)."""
    for k in range(len(R)):
        s_k, R[k], t[k] = umeyama(nocs[k], points[k])
        size[k] *= s_k / np.linalg.norm(size[k])


def _labels_by_source(dataset) -> list[tuple[object, list]]:
    """(source dataset, its instances' labels in order) for each source of a training.datasets
    MixedDataset (or the one InstanceDataset), read from the extracted labels (no point sampling)."""
    return [(d, [d.frame_instances(f).instances[j].label for f, j in d.items]) for d in getattr(dataset, "datasets", [dataset])]


def label_arrays(dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cls_ids (K,), sizes (K, 3) m, rotations (K, 3, 3)) of every instance of a
    training.datasets MixedDataset / InstanceDataset."""
    labels = [lab for _, labs in _labels_by_source(dataset) for lab in labs]
    if not labels:
        raise ValueError("label_arrays: the dataset has no instances")
    return (np.array([lab.cls_id for lab in labels], np.int64),
            np.stack([lab.s * np.asarray(lab.nocs_extents, np.float64) for lab in labels]),
            np.stack([np.asarray(lab.R, np.float64) for lab in labels]))


def apparent_sizes(dataset) -> np.ndarray:
    """(K,) ``z side / f`` in metres of every instance, in :func:`label_arrays`' order: the
    label's depth z, the longer edge of its box (pixels, the side of the square crop that
    nocsforge_readers.instances cuts around it) and the focal length of its source's K."""
    out = []
    for d, labels in _labels_by_source(dataset):
        if labels:
            boxes = np.array([lab.bbox for lab in labels], np.float64).reshape(-1, 4)
            side = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
            z = np.array([lab.t[2] for lab in labels], np.float64)
            out.append(box_apparent_size(z, side, d.index.K))
    return np.concatenate(out) if out else np.zeros(0)

