"""Readers of one RGB-D frame's files: intrinsics YAML / JSON, colour and depth images
(formats in :mod:`datagen.assets.background_folders`); an unusable file raises a background
:class:`~nocsforge_core.skips.Skipped`."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from nocsforge_core.errors import parse_yaml
from nocsforge_core.skips import Skipped

__all__ = ["EXR_DEPTH_CHANNELS", "IntrinsicsError", "read_intrinsics",
           "decode_image", "read_depth"]

EXR_DEPTH_CHANNELS = ("Z", "depth.Z", "depth", "Y", "R")


class IntrinsicsError(ValueError):
    """Missing or malformed intrinsics (raised while indexing, before any rendering)."""


def read_intrinsics(path: str | Path) -> tuple[np.ndarray, tuple[int, int] | None]:
    """``(K (3, 3), (width, height) or None)`` from a YAML / JSON intrinsics file."""
    path = Path(path)
    try:
        text = path.read_text()
        doc = json.loads(text) if path.suffix.lower() == ".json" else parse_yaml(text, str(path))
    except (OSError, ValueError) as e:  # ConfigError (invalid YAML, a duplicate key) is a ValueError
        raise IntrinsicsError(f"intrinsics file {path}: unreadable ({e})") from None
    if isinstance(doc, dict):
        for key in ("intrinsics", "camera"):
            if isinstance(doc.get(key), dict):
                doc = doc[key]
                break
    if not isinstance(doc, dict):
        raise IntrinsicsError(f"intrinsics file {path}: expected a mapping with fx, fy, cx, cy or K, "
                              f"got {type(doc).__name__}")
    try:
        if "K" in doc:
            K = np.asarray(doc["K"], dtype=np.float64).reshape(3, 3)
        elif all(k in doc for k in ("fx", "fy", "cx", "cy")):
            K = np.array([[doc["fx"], 0.0, doc["cx"]], [0.0, doc["fy"], doc["cy"]], [0.0, 0.0, 1.0]],
                         dtype=np.float64)
        else:
            raise IntrinsicsError(f"intrinsics file {path}: expected keys fx, fy, cx, cy or K (3x3), "
                                  f"got keys {sorted(doc)}")
    except (TypeError, ValueError) as e:
        if isinstance(e, IntrinsicsError):
            raise
        raise IntrinsicsError(f"intrinsics file {path}: K must be 3x3 numbers (or fx, fy, cx, cy "
                              f"numbers): {e}") from None
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise IntrinsicsError(f"intrinsics file {path}: expected positive finite fx, fy and a last row "
                              f"0 0 1, got K={K.tolist()}")
    size = None
    if "width" in doc or "height" in doc:
        try:
            size = (int(doc["width"]), int(doc["height"]))
        except (KeyError, TypeError, ValueError):
            raise IntrinsicsError(f"intrinsics file {path}: width and height must both be integers") from None
    return K, size


def header_size(data: bytes, path: Path) -> tuple[int, int] | None:
    """(width, height) from an image's header, without decoding it (None: a format PIL does not
    know, left to OpenCV); a background Skipped for a decompression bomb (more pixels than
    PIL's limit, ``2 x Image.MAX_IMAGE_PIXELS``): a 30 KB PNG can decode to gigabytes."""
    import io
    import warnings

    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data)) as image:
                return image.size
    except Image.DecompressionBombError as err:
        raise Skipped.background("unreadable", path, f"not decoded: {err}") from None
    except Exception:  # noqa: BLE001 - not an image PIL reads; OpenCV decides
        return None


def decode_image(data: bytes, flags: int, path: Path) -> np.ndarray:
    header_size(data, path)  # a bomb is refused before OpenCV allocates it
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if img is None:
        raise Skipped.background("unreadable", path, "OpenCV could not decode it")
    return img


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            channels = f.channels()
            name = next((c for c in EXR_DEPTH_CHANNELS if c in channels), None)
            if name is None:
                raise Skipped.background("bad_depth_format", path, f"no depth channel among {sorted(channels)}; "
                                        f"expected one of {EXR_DEPTH_CHANNELS}")
            return np.asarray(channels[name].pixels, dtype=np.float32)
    except Skipped:
        raise
    except Exception as e:  # OpenEXR raises RuntimeError / OSError for bad files
        raise Skipped.background("unreadable", path, f"{type(e).__name__}: {e}") from None


def read_depth(path: str | Path, depth_unit_m: float, data: bytes | None = None) -> np.ndarray:
    """(H, W) float32 metres from a depth file (formats in the module docstring)."""
    path = Path(path)
    if path.suffix.lower() == ".exr":
        depth = _read_exr(path)
    else:
        raw = decode_image(path.read_bytes() if data is None else data, cv2.IMREAD_UNCHANGED, path)
        if raw.ndim == 3 and raw.dtype == np.uint8 and raw.shape[2] >= 3:
            raw = raw[:, :, 1].astype(np.uint16) * 256 + raw[:, :, 2]  # legacy NOCS G*256+B
        if raw.ndim != 2:
            raise Skipped.background("bad_depth_format", path, f"expected one channel, got shape {raw.shape}")
        if raw.dtype == np.uint16 or raw.dtype == np.int32:
            depth = raw.astype(np.float64) * depth_unit_m
        elif raw.dtype in (np.float32, np.float64):
            depth = raw  # float images hold metres
        else:
            raise Skipped.background("bad_depth_format", path, f"expected uint16 or float depth, got {raw.dtype}")
    depth = np.asarray(depth, np.float32)
    return np.where(np.isfinite(depth) & (depth > 0), depth, np.float32(0.0)).astype(np.float32)
