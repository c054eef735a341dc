"""The camera25 layout as the field's own code reads it (SPD's preprocessing, the HS-Pose /
GPV-Pose loaders), checked at the format level with no outside code: the tree as the release
unpacks, model.obj as SPD's ``load_obj`` reads it, the CAMERA z convention against the NOCS
map, SPD's mug convention, label types, and the pickles loaded under numpy 1.23.
The public code itself runs in tests/datagen/test_public_code.py (when it is present)."""
import json
import pickle
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from datagen.config import load_scene
from datagen.generate import generate
from nocsforge_core.camera25 import frame_prefix, portable_pickle
from nocsforge_readers.base import open_dataset
from nocsforge_testing import REPO

N_TRAIN, N_VAL = 2, 2
CATEGORY_SYNSETS = {1: "02876657", 2: "02880940", 3: "02942699", 4: "02946921", 5: "03642806", 6: "03797390"}


@pytest.fixture(scope="module")
def c25(tmp_path_factory):
    """A 4-frame camera25 dataset of the default scene (seed 0: bottles, bowls, a camera, a
    laptop and mugs are in it; the tests check that they are)."""
    out = tmp_path_factory.mktemp("c25") / "data"
    generate(load_scene(), out, frames=N_TRAIN + N_VAL, val_frames=N_VAL, seed=0, progress=False, preview=False,
             layout="camera25", log=lambda s: None)
    return out


def frames(root: Path):
    """(split, prefix) of every written frame; fails when there is none."""
    out = [(s, frame_prefix(root, s, i, "camera25")) for s, n in (("train", N_TRAIN), ("val", N_VAL)) for i in range(n)]
    out = [(s, p) for s, p in out if Path(f"{p}_meta.txt").is_file()]
    assert len(out) == N_TRAIN + N_VAL
    return out


def spd_obj_positions(path: Path) -> np.ndarray:
    """The rule of SPD's ``lib/utils.py:load_obj``: every ``v`` line, split, every number after
    the tag taken as the vertex (a line with colours would give 6 numbers, and np.cross fails)."""
    rows = []
    for line in path.read_text().splitlines():
        if line[:2] == "v ":
            rows.append([float(x) for x in line[2:].strip().split(" ")])
    assert rows and {len(r) for r in rows} == {3}, f"{path}: v lines must hold x y z only"
    return np.array(rows)


def spd_obj_mesh(path: Path) -> trimesh.Trimesh:
    faces = [[int(x.split("/")[0]) - 1 for x in line.split()[1:]] for line in path.read_text().splitlines()
             if line.startswith("f ")]
    return trimesh.Trimesh(spd_obj_positions(path), np.array(faces), process=False)


def meta_lines(prefix: Path) -> list[list[str]]:
    return [line.split() for line in Path(f"{prefix}_meta.txt").read_text().splitlines() if line.strip()]


def test_tree_is_the_release_tree(c25):
    for split in ("train", "val"):
        assert (c25 / "CAMERA" / split / "00000").is_dir() and not (c25 / split).exists()
        assert (c25 / "camera_full_depths" / split / "00000").is_dir()
        assert (c25 / "obj_models" / split).is_dir()
    for split, p in frames(c25):
        for suffix in ("color.png", "coord.png", "depth.png", "mask.png", "meta.txt", "label.pkl"):
            assert Path(f"{p}_{suffix}").is_file(), (p, suffix)
        assert (c25 / "camera_full_depths" / split / p.parent.name / f"{p.name}_composed.png").is_file()
    assert (c25 / "manifest.json").is_file() and (c25 / "obj_models" / "mug_meta.pkl").is_file()
    assert pickle.loads((c25 / "Real" / "train" / "mug_handle.pkl").read_bytes()) == {}
    assert (c25 / "Real" / "test").is_dir()  # SPD's create_img_list lists Real/{train,test}
    for split, n in (("train", N_TRAIN), ("val", N_VAL)):
        assert {p.name for p in (c25 / "obj_models" / split).iterdir()} >= set(CATEGORY_SYNSETS.values())
        listed = (c25 / "CAMERA" / f"{split}_list.txt").read_text().splitlines()
        assert listed == [f"{split}/00000/{i:04d}" for i in range(n)]
    assert json.loads((c25 / "manifest.json").read_text())["layout"] == "camera25"


def test_resume_and_both_readers_on_the_new_tree(c25):
    summary = generate(load_scene(), c25, frames=N_TRAIN + N_VAL, val_frames=N_VAL, seed=0, progress=False,
                       preview=False, layout="camera25", log=lambda s: None)
    assert summary.written == 0 and summary.already_done == N_TRAIN + N_VAL
    for layout in ("auto", "camera25"):
        ix = open_dataset(c25, layout, "train")
        assert len(ix) == N_TRAIN  # the camera25 reader lists the folder's 8 absent frames as missing
        rec = ix.read(0)
        assert rec.instances and all(g.cls_id > 0 for g in rec.instances)


def test_model_obj_positions_only_and_bbox_txt(c25):
    objs = sorted((c25 / "obj_models").glob("*/*/*/model.obj"))
    assert len(objs) >= 5
    for obj in objs:
        pos = spd_obj_positions(obj)
        assert sum(line.startswith("f ") for line in obj.read_text().splitlines()) > 0  # faces stay
        bbox = np.loadtxt(obj.parent / "bbox.txt")
        assert bbox.shape == (2, 3)
        np.testing.assert_allclose(bbox[0], pos.max(axis=0), atol=1e-6)  # max row, then min row
        np.testing.assert_allclose(bbox[1], pos.min(axis=0), atol=1e-6)
        assert abs(np.linalg.norm(bbox[0] - bbox[1]) - 1) < 1e-4  # NOCS: unit box diagonal


def test_label_types_as_spd_writes_them(c25):
    classes = set()
    for _, p in frames(c25):
        raw = Path(f"{p}_label.pkl").read_bytes()
        assert b"numpy._core" not in raw
        lab = pickle.loads(raw)
        n = len(lab["class_ids"])
        assert n > 0
        for key in ("class_ids", "instance_ids", "handle_visibility"):
            assert type(lab[key]) is list and all(type(v) is int for v in lab[key]), key
        assert type(lab["model_list"]) is list and all(type(v) is str for v in lab["model_list"])
        assert lab["bboxes"].dtype == np.int32 and lab["bboxes"].shape == (n, 4)
        for key, shape in (("scales", (n,)), ("rotations", (n, 3, 3)), ("translations", (n, 3)), ("size", (n, 3))):
            assert lab[key].dtype == np.float32 and lab[key].shape == shape, key
        lab["class_ids"].index(lab["class_ids"][0])  # HS-Pose's per_obj mode
        classes |= set(lab["class_ids"])
    assert {3, 5, 6} <= classes  # the mirrored and the re-centred categories are all there


def _instance_pixels(prefix: Path, inst_id: int):
    """(NOCS values, camera points in m) of an instance's pixels with depth (composed depth)."""
    mask = cv2.imread(f"{prefix}_mask.png")[:, :, 2]
    coord = cv2.imread(f"{prefix}_coord.png")[:, :, ::-1].astype(np.float64) / 255
    coord[..., 2] = 1 - coord[..., 2]
    depth = cv2.imread(f"{prefix}_depth.png", -1).astype(np.float64) / 1000  # object-only depth
    rows, cols = np.nonzero((mask == inst_id) & (depth > 0))
    z = depth[rows, cols]
    X = np.stack([(cols - 319.5) * z / 577.5, (rows - 239.5) * z / 577.5, z], 1)
    return coord[rows, cols] - 0.5, X


def test_camera_z_convention_against_the_nocs_map(c25):
    """SPD flips z of CAMERA model points: after that flip, the model must match the NOCS map
    (and, mirrored the other way, must not, for the categories that are not symmetric)."""
    checked = set()
    for split, p in frames(c25):
        for inst_id, cls_id, synset, model_id in meta_lines(p):
            if int(cls_id) not in (3, 5):
                continue
            nocs, _ = _instance_pixels(p, int(inst_id))
            if len(nocs) < 200:
                continue
            mesh = spd_obj_mesh(c25 / "obj_models" / split / synset / model_id / "model.obj")
            pts = trimesh.sample.sample_surface(mesh, 20000, seed=np.random.default_rng(0))[0]
            flipped = np.median(cKDTree(pts * [1, 1, -1]).query(nocs)[0])
            as_given = np.median(cKDTree(pts).query(nocs)[0])
            assert flipped < 0.006 and as_given > 2 * flipped, (model_id, flipped, as_given)
            checked.add(int(cls_id))
    assert checked == {3, 5}


def test_mug_labels_and_mug_meta_follow_spd(c25):
    """A mug's label is SPD's body-centred one: camera points mapped back with it are the NOCS
    map's points shifted and scaled by its mug_meta entry, and mostly inside the re-centred box."""
    mug_meta = pickle.loads((c25 / "obj_models" / "mug_meta.pkl").read_bytes())
    mugs = sorted(p.name for p in (c25 / "obj_models").glob("*/03797390/*"))
    assert mugs and sorted(mug_meta) == mugs
    n_checked = 0
    for _, p in frames(c25):
        lab = pickle.loads(Path(f"{p}_label.pkl").read_bytes())
        for k, cls in enumerate(lab["class_ids"]):
            if cls != 6:
                continue
            shift, scale = mug_meta[lab["model_list"][k]]
            assert shift.shape == (3,) and shift[1] == shift[2] == 0 and type(scale) is float
            nocs, X = _instance_pixels(p, lab["instance_ids"][k])
            R, t, s = (lab[key][k].astype(np.float64) for key in ("rotations", "translations", "scales"))
            body = (X - t) @ R / s
            np.testing.assert_allclose(body, scale * (nocs + shift), atol=0.006)
            half = lab["size"][k] / 2
            assert np.mean(np.all(np.abs(body) <= half + 0.01, axis=1)) >= 0.98
            n_checked += 1
    assert n_checked >= 2


NUMPY1_CHECK = r"""
import glob, json, pickle, sys
import numpy as np
assert np.__version__ == "1.23.5", np.__version__
root = sys.argv[1]
labels = sorted(glob.glob(root + "/CAMERA/*/*/*_label.pkl"))
out = {"labels": len(labels)}
for path in labels:
    with open(path, "rb") as f:
        d = pickle.load(f)
    assert isinstance(d["class_ids"], list) and isinstance(d["instance_ids"], list), path
    assert isinstance(d["model_list"], list) and all(isinstance(m, str) for m in d["model_list"]), path
    assert d["rotations"].dtype == np.float32 and d["bboxes"].dtype == np.int32, path
    assert d["translations"].shape == (len(d["class_ids"]), 3), path
with open(root + "/obj_models/mug_meta.pkl", "rb") as f:
    meta = pickle.load(f)
assert all(v[0].shape == (3,) and isinstance(v[1], float) for v in meta.values())
out["mugs"] = len(meta)
with open(root + "/Real/train/mug_handle.pkl", "rb") as f:
    assert pickle.load(f) == {}
print(json.dumps(out))
"""


def numpy1_python() -> str:
    """The numpy 1.23.5 venv's python (scripts/numpy1_venv.sh, cached under .cache/); the test
    skips only when PyPI cannot be reached to make it."""
    run = subprocess.run(["bash", str(REPO / "scripts" / "numpy1_venv.sh"), sys.executable],
                         capture_output=True, text=True, timeout=300)
    if run.returncode == 3:
        pytest.skip(f"cannot make the numpy 1.23.5 venv: {run.stderr.strip().splitlines()[-1]}")
    assert run.returncode == 0, run.stderr
    return run.stdout.strip().splitlines()[-1]


@pytest.mark.slow  # the first run makes the venv (~15 s)
def test_pickles_load_under_numpy_1_23(c25):
    run = subprocess.run([numpy1_python(), "-c", NUMPY1_CHECK, str(c25)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout)
    assert got["labels"] == N_TRAIN + N_VAL and got["mugs"] >= 1


def test_portable_pickle_refuses_numpy_scalars():
    with pytest.raises(TypeError, match="numpy scalar"):
        portable_pickle({"s": np.float32(1.0)})
    data = {"a": np.arange(4, dtype=np.float32), "b": [1, "x"]}
    back = pickle.loads(portable_pickle(data))
    assert back["b"] == [1, "x"] and back["a"].dtype == np.float32 and np.array_equal(back["a"], data["a"])
