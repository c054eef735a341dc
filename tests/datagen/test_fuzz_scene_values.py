"""Issue 27: hypothesis throws hostile values at every scene key and hostile ids at the path check.

Scene values: each leaf of the default scene is replaced by a value of a wrong type, a huge or
tiny number, NaN / infinity, a negative, a long string or a nested container. The loader must
accept it or raise one ConfigError in the project's format (a line naming the file, then one
line per bad key, each shown value capped), fast, never another exception. A scene it accepts
must be one the frame code can use: every float finite, every range ordered, the principal
point and margins inside the image.

Dataset ids: whatever a ``_meta.txt`` holds, an id ``check_data_name`` accepts joins into a
path inside the dataset.
"""
from __future__ import annotations

import math
import os
from datetime import timedelta
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from datagen.config import ConfigError, scene_from_dict, scene_to_dict
from nocsforge_core.files import check_data_name

FUZZ = settings(max_examples=30, deadline=timedelta(seconds=5), derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])

DEFAULT = scene_to_dict(scene_from_dict({}, "default"))


def _leaves(d, prefix=()):
    for k, v in d.items():
        if isinstance(v, dict) and v and k != "intrinsics":
            yield from _leaves(v, prefix + (k,))
        else:
            yield prefix + (k,)


LEAVES = sorted(_leaves(DEFAULT))
HOSTILE = st.one_of(
    st.sampled_from([float("nan"), float("inf"), -float("inf"), -1, 0, 1e308, -1e308, 2**63, "", "x" * 10_000,
                     None, True, [], {}, [1], [1, 2, 3], [5, 1], [float("nan"), 1], {"a": 1}, "-1",
                     {"fx": 1, "fy": 1, "cx": 1e9, "cy": 0}, [-0.5, -0.1]]),
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**12, 10**12), st.text(max_size=40),
    st.lists(st.floats(-1e6, 1e6), max_size=3))


def _set(d: dict, path: tuple, value) -> dict:
    out = dict(d)
    if len(path) == 1:
        out[path[0]] = value
    else:
        out[path[0]] = _set(d[path[0]], path[1:], value)
    return out


def _finite(v) -> bool:
    if isinstance(v, float):
        return math.isfinite(v)
    if isinstance(v, dict):
        return all(_finite(x) for x in v.values())
    if isinstance(v, (list, tuple)):
        return all(_finite(x) for x in v)
    return True


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(LEAVES), HOSTILE), min_size=1, max_size=3))
def test_hostile_scene_values_load_or_fail_in_one_config_error(edits):
    data = DEFAULT
    for path, value in edits:
        data = _set(data, path, value)
    try:
        cfg = scene_from_dict(data, "fuzz.yaml")
    except ConfigError as err:
        lines = str(err).splitlines()
        assert lines[0] == "fuzz.yaml: invalid configuration" or (len(lines) == 1 and lines[0].startswith("fuzz.yaml"))
        assert all(ln.startswith("  ") for ln in lines[1:]) and len(str(err)) < 20_000
        return
    got = scene_to_dict(cfg)
    assert _finite({k: v for k, v in got.items() if k not in ("output", "shape_augment")})
    cam = cfg.camera
    if isinstance(cam.intrinsics, dict):
        assert cam.intrinsics["fx"] > 0 and cam.intrinsics["fy"] > 0
        assert abs(cam.intrinsics["cx"] - cam.width / 2) <= cam.intrinsics["fx"] * math.tan(math.radians(70)) + 1e-6
    assert 2 * cfg.placement.image_margin_px < min(cam.width, cam.height)
    assert cfg.render.min_visible_pixels <= cam.width * cam.height
    for r in (cfg.lights.ambient, cfg.lights.directional_intensity, cfg.harmonize.blur_sigma_px,
              cfg.objects.count, cfg.objects.distractors, cfg.objects.distractor_diagonal_m):
        assert r[0] <= r[1]
    assert cfg.objects.distractor_diagonal_m[0] > 0


@FUZZ
@given(st.lists(st.sampled_from(list("ab./\\~ \0") + ["..", "%2e", "\u2024", "//"]), max_size=8).map("".join))
def test_an_accepted_id_stays_inside_the_dataset(name):
    root = Path("/data/ds/obj_models/train")
    try:
        check_data_name(name, source="m.txt")
    except ValueError as err:
        assert str(err).startswith("m.txt: model id ") and "\n" not in str(err)
        return
    joined = Path(os.path.normpath(root / name))
    assert joined == root or root in joined.parents
