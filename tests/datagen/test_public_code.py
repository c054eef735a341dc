"""The field's own code, unchanged, on a small `nocsforge generate --layout camera25` dataset:
SPD's preprocessing (mentian/object-deformnet ``preprocess/shape_data.py`` and ``pose_data.py``)
builds its files, then the HS-Pose and GPV-Pose ``PoseDataset`` (Lynne-Zheng-Linfang/HS-Pose,
lolrudy/GPV_Pose ``datasets/load_data.py``) and Query6DoF's (hustvl/Query6DoF
``dataset/pose_dataset.py``) load every train and val instance. SGPA's ``data/pose_dataset.py``
is SPD's file unchanged (docs/public-code.md), so it has no test of its own here. And SPD's
``annotate_real_train`` on a REAL275 train folder in the release's naming.

Needs, outside the project: ``NOCSFORGE_PUBLIC_CODE`` = a folder holding the checkouts
``object-deformnet``, ``HS-Pose`` and ``GPV_Pose`` (and ``Query6DoF``, whose test skips without
it), and a Python with what they import (numpy 1.23, torch, torchvision, mmcv 1.x, opencv, h5py,
absl-py, matplotlib, tqdm; mmengine for Query6DoF): ``NOCSFORGE_PUBLIC_PYTHON``, else
``$NOCSFORGE_PUBLIC_CODE/venv/bin/python``. Skips, saying which, when any is absent. See
docs/public-code.md.

The only change to their code's run: the ``random`` module their loaders draw the frame and
the instance with is replaced by a queue of the (frame, instance) pairs to load, so every
instance is loaded once; HS-Pose's mask noise and Query6DoF's augmentation are turned off by
their own switches.

Each loader test prints, and puts in its failure message, the worst value per split and
category: rotation (deg) and translation (mm) against nocsforge's labels, scale, the size the
loader trains on (%), against the model's own box (rim %), and the least fraction of points
inside the model box.
"""
import json
import os
import pickle
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from datagen.config import load_scene
from datagen.generate import generate
from nocsforge_core.camera25 import read_bbox_extents, undo_spd_mug
from nocsforge_core.categories import REAL_K
from nocsforge_readers import open_dataset
from nocsforge_testing.synthetic_data import (demo_objects, render_frame, write_real275_dataset,
                                              write_real275_release_extras)

pytestmark = [pytest.mark.slow, pytest.mark.integration]

REPOS = ("object-deformnet", "HS-Pose", "GPV_Pose")
N_TRAIN, N_VAL, SEED = 10, 4, 0
NAMES = {1: "bottle", 2: "bowl", 3: "camera", 4: "can", 5: "laptop", 6: "mug"}


def _public() -> tuple[Path, str]:
    root = os.environ.get("NOCSFORGE_PUBLIC_CODE")
    if not root:
        pytest.skip("NOCSFORGE_PUBLIC_CODE is not set (a folder with the object-deformnet, HS-Pose and "
                    "GPV_Pose checkouts; see docs/public-code.md)")
    root = Path(root)
    missing = [r for r in REPOS if not (root / r).is_dir()]
    if missing:
        pytest.skip(f"NOCSFORGE_PUBLIC_CODE={root} has no checkout of {missing}")
    py = os.environ.get("NOCSFORGE_PUBLIC_PYTHON") or str(root / "venv" / "bin" / "python")
    if not Path(py).is_file():
        pytest.skip(f"no Python for the public code: set NOCSFORGE_PUBLIC_PYTHON (looked for {py})")
    probe = subprocess.run([py, "-c", "import numpy, torch, torchvision.transforms, mmcv, cv2, h5py, absl, "
                                      "matplotlib, tqdm; assert hasattr(mmcv, 'load'); print(numpy.__version__)"],
                           capture_output=True, text=True, timeout=120)
    if probe.returncode != 0:
        last = (probe.stderr.strip().splitlines() or ["?"])[-1]
        pytest.skip(f"{py} cannot import what the public code needs: {last}")
    return root, py


@pytest.fixture(scope="module")
def public():
    return _public()


@pytest.fixture(scope="module")
def data(public, tmp_path_factory):
    """A camera25 dataset after SPD's preprocessing, with nocsforge's own labels and mug_meta
    kept from before SPD rewrote them (``ours``)."""
    root, py = public
    out = tmp_path_factory.mktemp("public") / "data"
    generate(load_scene(), out, frames=N_TRAIN + N_VAL, val_frames=N_VAL, seed=SEED, progress=False, preview=False,
             layout="camera25", log=lambda s: None)
    ours = {"labels": {}, "mug_meta": pickle.loads((out / "obj_models" / "mug_meta.pkl").read_bytes())}
    for split in ("train", "val"):
        for line in (out / "CAMERA" / f"{split}_list.txt").read_text().split():
            ours["labels"][line] = pickle.loads((out / "CAMERA" / f"{line}_label.pkl").read_bytes())
    run = subprocess.run([py, "-c", SPD_PREPROCESS, str(out)], cwd=root / "object-deformnet" / "preprocess",
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    return out, ours


# SPD's functions as its preprocess/README runs them (cwd: preprocess/, as they expect). The
# CAMERA val labels come with nocsforge (SPD's annotate_test_data needs the NOCS results
# files), so val_list.txt is nocsforge's.
SPD_PREPROCESS = r"""
import os, sys
import numpy as np
np.random.seed(0)  # SPD samples model points and RANSAC draws with numpy's global generator
data = sys.argv[1]
import shape_data, pose_data
shape_data.save_nocs_model_to_file(os.path.join(data, "obj_models"))
pose_data.create_img_list(data)
pose_data.annotate_camera_train(data)
"""

# One loader's PoseDataset, every instance of every listed frame once.
LOAD = r"""
import json, os, pickle, random, sys
repo, data, mode, name = sys.argv[1:5]
sys.path.insert(0, repo)
os.chdir(repo)
import numpy as np
if name == "Query6DoF":
    import dataset.pose_dataset as ld
else:
    from config.config import *  # the repo's flags
    from absl import flags
    FLAGS = flags.FLAGS
    FLAGS([name, "--roi_mask_pro=0"])  # mask noise off
    import datasets.load_data as ld
np.random.seed(0)  # the loaders' point subsampling and augmentation draws


class Queue:
    # randint draws the loader's frame (HS-Pose) and instance (all three) from a queue
    def __init__(self):
        self.q = []
    def randint(self, a, b):
        if not self.q:
            raise LookupError("the loader skipped the item and drew another")
        v = self.q.pop(0)
        assert a <= v <= b, (a, v, b)
        return v
    def __getattr__(self, attr):
        return getattr(random, attr)


queue = Queue()
ld.random = queue
if name == "Query6DoF":
    # its own switch for the training augmentation (random box, rotation and bending deformations)
    ds = ld.PoseDataset("CAMERA", mode, data, n_pts=1024, vis=False, use_augment=False)
else:
    ds = ld.PoseDataset(source="CAMERA", mode=mode, data_dir=data)
out = []
for f, line in enumerate(ds.img_list):
    with open(os.path.join(data, line + "_label.pkl"), "rb") as fh:
        gts = pickle.load(fh)
    for k, inst in enumerate(gts["instance_ids"]):
        queue.q = [f, k] if name == "HS-Pose" else [k]
        rec = {"line": line[len("CAMERA/"):], "inst": int(inst), "cls": int(gts["class_ids"][k])}
        try:
            # Query6DoF reads item i from frame ds.random[i] (a permutation it shuffles once)
            d = ds[ds.random.index(f)] if name == "Query6DoF" else ds[f]
        except LookupError as err:
            rec["error"] = str(err)
            out.append(rec)
            continue
        d = {key: (v.numpy() if hasattr(v, "numpy") else v) for key, v in d.items()}
        if name == "Query6DoF":
            d = {"rotation": d["R"], "translation": d["t"], "nocs_scale": d["s"], "fsnet_scale": d["dimension_delta"],
                 "mean_shape": d["mean_shape"], "pcl_in": d["points"], "model_point": d["model"],
                 **({"handle_visibility": int(d["handle_visiblity"])} if "handle_visiblity" in d else {})}
        if "pcl_in" in d:
            pcl = d["pcl_in"]
        else:  # GPV-Pose hands the crop (depth in mm): its points, back-projected as HS-Pose does
            K, z = d["cam_K"], d["roi_depth"].reshape(-1).astype(np.float64)
            ok = (z > 0) & (d["roi_mask_deform"].reshape(-1) > 0)
            u, v, z = d["roi_coord_2d"][0].reshape(-1)[ok], d["roi_coord_2d"][1].reshape(-1)[ok], z[ok]
            pcl = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], -1) / 1000.0
        rec.update({key: np.asarray(d[key]).tolist() for key in ("rotation", "translation", "fsnet_scale", "mean_shape", "nocs_scale")})
        if "handle_visibility" in d:
            rec["handle_visibility"] = d["handle_visibility"]
        rec["pcl"] = np.asarray(pcl, np.float64).tolist()
        rec["model"] = np.asarray(d["model_point"]).tolist()
        out.append(rec)
print("RESULT " + json.dumps(out))
"""


def load_all(public, data_dir: Path, repo: str, mode: str) -> list[dict]:
    root, py = public
    run = subprocess.run([py, "-c", LOAD, str(root / repo), str(data_dir) + "/", mode, repo],
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    line = next(x for x in run.stdout.splitlines() if x.startswith("RESULT "))
    return json.loads(line[len("RESULT "):])


def angle_deg(Ra, Rb) -> float:
    """The angle between two rotations from the chord (arccos of the trace loses ~0.03 deg to
    float32 rounding near 0): ||Ra - Rb||_F = 2 sqrt(2) sin(angle / 2)."""
    d = np.linalg.norm(np.asarray(Ra, np.float64) - np.asarray(Rb, np.float64))
    return float(np.degrees(2 * np.arcsin(min(1.0, d / (2 * np.sqrt(2))))))


def tight(label: dict, k: int, mug_meta: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, t, s) of instance k in the NOCS map's (tight-box) frame: mugs mapped back from SPD's
    body-centred label with the mug_meta that made it."""
    R, t, s = (np.asarray(label[key][k], np.float64) for key in ("rotations", "translations", "scales"))
    if label["class_ids"][k] == 6:
        t, s = undo_spd_mug(R, t, float(s), *mug_meta[label["model_list"][k]][:2])
    return R, t, float(s)


SYNSETS = {1: "02876657", 2: "02880940", 3: "02942699", 4: "02946921", 5: "03642806", 6: "03797390"}
SYMMETRIC = (1, 2, 4)  # bottle, bowl, can: Query6DoF turns their label about y to a canonical one


def loader_size_reference(repo: str, model: np.ndarray) -> np.ndarray:
    """The model extents (NOCS units) a loader's ``fsnet_scale + mean_shape`` is made of:
    HS-Pose and GPV-Pose take the box of the 1024 model points SPD sampled; Query6DoF takes
    ``2 max|x|`` instead of the x extent (datasets/pose_dataset.py ``get_fs_net_scale``)."""
    ext = model.max(0) - model.min(0)
    if repo == "Query6DoF":
        ext[0] = 2 * np.abs(model[:, 0]).max()
    return ext


def table(repo: str, worst: dict) -> str:
    rows = [f"{repo}: worst per split and category (deg, mm: pose vs nocsforge's label; size %: loader's "
            f"size vs nocsforge's scale x the loaded model points; rim %: vs the model's bbox.txt; inside: "
            f"min fraction of pcl_in in the model box)"]
    for (split, name), w in sorted(worst.items()):
        rows.append(f"  {split:5} {name:7} n {w['n']:2d}  deg {w['deg']:.3f}  mm {w['mm']:.3f}  scale % {w['scale_pct']:.3f}"
                    f"  size % {w['size_pct']:.3f}  rim % {w['rim_pct']:.2f}  inside {w['inside']:.3f}")
    return "\n".join(rows)


def check_loader(public, data, repo: str) -> dict:
    out, ours = data
    spd_meta = pickle.loads((out / "obj_models" / "mug_meta.pkl").read_bytes())
    stats = {"loaded": 0, "classes": set(), "worst": {}}
    for split, mode in (("train", "train"), ("val", "test")):
        recs = load_all(public, out, repo, mode)
        listed = (out / "CAMERA" / f"{split}_list.txt").read_text().split()
        expected = sum(len(pickle.loads((out / "CAMERA" / f"{x}_label.pkl").read_bytes())["instance_ids"]) for x in listed)
        assert len(recs) == expected > 0
        for rec in recs:
            assert "error" not in rec, rec
            mine = ours["labels"][rec["line"]]
            k = mine["instance_ids"].index(rec["inst"])
            model_id = mine["model_list"][k]
            R0, t0, s0 = tight(mine, k, ours["mug_meta"])
            # the loaded label is SPD's (train, recovered by pose_data.py) or ours (val)
            label = pickle.loads((out / "CAMERA" / f"{rec['line']}_label.pkl").read_bytes())
            meta = spd_meta if split == "train" else ours["mug_meta"]
            j = label["instance_ids"].index(rec["inst"])
            R_loaded = np.array(rec["rotation"])
            if repo == "Query6DoF" and rec["cls"] in SYMMETRIC:  # same symmetry axis, same t
                assert np.allclose(R_loaded[:, 1], label["rotations"][j][:, 1], atol=1e-5), rec["line"]
            else:
                assert np.allclose(R_loaded, label["rotations"][j]), rec["line"]
            assert np.allclose(rec["translation"], label["translations"][j]), rec["line"]
            if "handle_visibility" in rec:  # Query6DoF's test mode reads it
                assert rec["handle_visibility"] == label["handle_visibility"][j]
            R1, t1, s1 = tight(label, j, meta)
            err = {"deg": angle_deg(R0, R1), "mm": 1000 * float(np.linalg.norm(t0 - t1)), "scale_pct": 100 * abs(s1 / s0 - 1)}
            # The size the loader trains on is made of the loaded model points (SPD's 1024
            # samples; for mugs re-centred and scaled by SPD's mug_meta) times the label's
            # scale: against nocsforge's scale times the same points it must agree within 1 %.
            model = np.array(rec["model"])
            size = np.array(rec["fsnet_scale"]) + np.array(rec["mean_shape"])
            ref = loader_size_reference(repo, model)
            if rec["cls"] == 6:  # SPD's mug points are scale * (tight + shift): back to the tight frame
                ref = ref / spd_meta[model_id][1]
            err["size_pct"] = 100 * float(np.max(np.abs(size / (s0 * ref) - 1)))
            # Against the model's own box (bbox.txt): the samples stop short of thin rims
            # and edges, as they do on the released models; reported, bounded loosely.
            ext = np.abs(read_bbox_extents(out / "obj_models" / split / SYNSETS[rec["cls"]] / model_id / "bbox.txt"))
            if repo == "Query6DoF" and rec["cls"] == 6:  # its 2 max|x| of a body-centred mug
                ext = None
            err["rim_pct"] = 0.0 if ext is None else 100 * float(np.max(np.abs(size / (s0 * ext) - 1)))
            # pcl_in mapped back with the loaded pose and scale, against the loaded model's box
            P = (np.array(rec["pcl"]) - np.array(rec["translation"])) @ R_loaded / rec["nocs_scale"]
            lo, hi = model.min(0) - 0.01, model.max(0) + 0.01  # 1024 sampled points: the box's edge
            if repo == "Query6DoF" and rec["cls"] in SYMMETRIC:
                # its label is turned about y, so the box's x and z are not the points' any more:
                # the test is the cylinder about y that holds the model (a flat bottle is no cylinder)
                r_max = np.hypot(model[:, 0], model[:, 2]).max() + 0.01
                err["inside"] = float(np.mean((np.hypot(P[:, 0], P[:, 2]) <= r_max) & (P[:, 1] >= lo[1]) & (P[:, 1] <= hi[1])))
            else:
                err["inside"] = float(np.mean(np.all((P >= lo) & (P <= hi), axis=1)))
            name = NAMES[rec["cls"]]
            worst = stats["worst"].setdefault((split, name), {"n": 0, "deg": 0.0, "mm": 0.0, "scale_pct": 0.0,
                                                              "size_pct": 0.0, "rim_pct": 0.0, "inside": 1.0})
            worst["n"] += 1
            for key, v in err.items():
                worst[key] = min(worst[key], v) if key == "inside" else max(worst[key], v)
            stats["loaded"] += 1
            stats["classes"].add(name)
    report = table(repo, stats["worst"])
    print(report)
    for (split, name), w in stats["worst"].items():
        where = f"{split} {name}\n{report}"
        # train: the labels SPD's pose_data.py recovered by RANSAC Umeyama (measured: <= 0.12 deg,
        # 0.2 mm, 0.05 %); val: nocsforge's own labels, loaded as written
        assert w["deg"] <= (0.2 if split == "train" else 0.1), where
        assert w["mm"] <= 0.5 and w["scale_pct"] <= 1.0, where
        assert w["size_pct"] <= 1.0, where
        # SPD's 1024 points stop short of a thin rim or edge (measured: up to 2.5 % for bowls,
        # cans and mugs, < 1 % otherwise); the release's models give the same shortfall
        assert w["rim_pct"] <= 3.0, where
        assert w["inside"] >= 0.98, where
    assert stats["classes"] == set(NAMES.values()), (stats["classes"], report)
    return stats


def test_spd_preprocessing_builds_its_files(data):
    out, ours = data
    for name in ("camera_train.pkl", "camera_val.pkl", "mug_meta.pkl"):
        assert (out / "obj_models" / name).is_file(), name
    spd_meta = pickle.loads((out / "obj_models" / "mug_meta.pkl").read_bytes())
    assert sorted(spd_meta) == sorted(ours["mug_meta"]) and spd_meta
    for m, (shift, scale) in spd_meta.items():  # SPD's rule on 1024 samples vs ours on the vertices
        assert np.abs(np.asarray(shift) - ours["mug_meta"][m][0]).max() < 0.01, (m, shift, ours["mug_meta"][m])
        assert abs(scale / ours["mug_meta"][m][1] - 1) < 0.02, (m, scale, ours["mug_meta"][m])
    listed = (out / "CAMERA" / "train_list.txt").read_text().split()
    assert len(listed) >= N_TRAIN - 1  # SPD keeps the frames it could label


def test_spd_model_points_match_the_nocs_map(data):
    """SPD flips z of CAMERA models when it samples them: camera and laptop points (not
    symmetric, so a mirror shows) must then lie on the NOCS map's surface."""
    import cv2

    out, ours = data
    models = pickle.loads((out / "obj_models" / "camera_train.pkl").read_bytes())
    checked = set()
    for line, lab in ours["labels"].items():
        if not line.startswith("train/"):
            continue
        mask = cv2.imread(str(out / "CAMERA" / f"{line}_mask.png"))[:, :, 2]
        coord = cv2.imread(str(out / "CAMERA" / f"{line}_coord.png"))[:, :, ::-1].astype(np.float64) / 255
        coord[..., 2] = 1 - coord[..., 2]
        for k, cls in enumerate(lab["class_ids"]):
            nocs = coord[mask == lab["instance_ids"][k]] - 0.5
            if cls in (3, 5) and len(nocs) > 200:
                pts = models[lab["model_list"][k]]
                # 95th percentile: SPD's 1024 points are ~0.03 apart; a mirror leaves a whole
                # side (a laptop's screen, a camera's lens) far from every point
                d = np.percentile(cKDTree(pts).query(nocs)[0], 95)
                mirrored = np.percentile(cKDTree(pts * [1, 1, -1]).query(nocs)[0], 95)
                assert d < 0.035 and mirrored > 2 * d, (lab["model_list"][k], d, mirrored)
                checked.add(cls)
    assert checked == {3, 5}


def test_hs_pose_loads_every_instance(public, data):
    check_loader(public, data, "HS-Pose")


def test_gpv_pose_loads_every_instance(public, data):
    check_loader(public, data, "GPV_Pose")


def test_query6dof_loads_every_instance(public, data):
    """Query6DoF (hustvl/Query6DoF ``dataset/pose_dataset.py``) reads SPD's files like SPD but
    differs in what it hands on: all the mask's points (no crop), ``handle_visibility`` in test
    mode, a canonical rotation for symmetric categories and its own size target."""
    if not (public[0] / "Query6DoF").is_dir():
        pytest.skip(f"NOCSFORGE_PUBLIC_CODE={public[0]} has no Query6DoF checkout")
    check_loader(public, data, "Query6DoF")


# SPD's REAL train annotation as its preprocess/README runs it: the lists, then PnP on the
# NOCS map with the scanned diagonal from <name>_norm.txt, mugs re-labelled by mug_meta.pkl.
SPD_REAL = r"""
import sys
import pose_data
pose_data.create_img_list(sys.argv[1])
pose_data.annotate_real_train(sys.argv[1])
"""


def test_spd_annotates_real_train(public, tmp_path):
    """A REAL275 train folder in the release's naming (tests/readers/test_real275_release.py):
    the poses SPD's ``annotate_real_train`` writes to ``_label.pkl`` are the rendered ones, and
    nocsforge's REAL275 reader then reads SPD's labels (mugs from the map, as for the release)."""
    root, py = public
    frames = []
    # variants 1 and 2: in variant 0 the camera (a wedge) shows two flat faces only, and SPD's
    # cv2.solvePnP on the 8-bit map lands in a mirrored minimum (164 deg off; nocsforge's RANSAC
    # Umeyama reader gets it within 0.5 deg): a flat-view weakness of PnP, not of the files
    for v in (1, 2):
        objs = demo_objects(v)
        for o in objs:
            o.model_id = f"{o.model_id}_norm"
        frames.append(render_frame(objs, K=REAL_K))
    write_real275_dataset(tmp_path, frames, split="train", gts=False)
    mug_meta = write_real275_release_extras(tmp_path, frames, split="train")
    for d in ("CAMERA/train", "CAMERA/val", "Real/test"):  # create_img_list lists all four
        (tmp_path / d).mkdir(parents=True, exist_ok=True)
    run = subprocess.run([py, "-c", SPD_REAL, str(tmp_path)], cwd=root / "object-deformnet" / "preprocess",
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (tmp_path / "Real" / "train_list.txt").read_text().split() == ["train/scene_1/0000", "train/scene_1/0001"]
    worst = {}
    for i, fr in enumerate(frames):
        prefix = tmp_path / "Real" / "train" / "scene_1" / f"{i:04d}"
        lab = pickle.loads(Path(f"{prefix}_label.pkl").read_bytes())
        assert sorted(lab["instance_ids"]) == [1, 2, 3]
        for k, inst in enumerate(lab["instance_ids"]):
            o = next(o for o in fr.objects if o.inst_id == inst)
            R, t, s = (np.asarray(lab[key][k], np.float64) for key in ("rotations", "translations", "scales"))
            assert lab["model_list"][k] == o.model_id and lab["class_ids"][k] == o.cls_id
            if o.cls_id == 6:
                t, s = undo_spd_mug(R, t, float(s), *mug_meta[o.model_id])
            w = worst.setdefault(NAMES[o.cls_id], {"deg": 0.0, "mm": 0.0, "scale_pct": 0.0})
            w["deg"] = max(w["deg"], angle_deg(R, o.R))
            w["mm"] = max(w["mm"], 1000 * float(np.linalg.norm(t - o.t)))
            w["scale_pct"] = max(w["scale_pct"], 100 * abs(float(s) / o.s - 1))
    report = "SPD annotate_real_train vs the rendered poses:\n" + "\n".join(
        f"  {name:7} " + "  ".join(f"{key} {v:.3f}" for key, v in w.items()) for name, w in sorted(worst.items()))
    print(report)
    for name, w in worst.items():
        # PnP on an 8-bit NOCS map (1/255 of the box per step) with the exact metric scale
        assert w["deg"] <= 0.5 and w["mm"] <= 2.0 and w["scale_pct"] <= 1e-4, f"{name}\n{report}"
    ix = open_dataset(tmp_path, "real275", "train")
    for i, fr in enumerate(frames):
        rec = ix.read(i, rgb=False)
        lab = pickle.loads((tmp_path / "Real" / "train" / "scene_1" / f"{i:04d}_label.pkl").read_bytes())
        assert sorted(x.inst_id for x in rec.instances) == [1, 2, 3]
        for x in rec.instances:
            j = lab["instance_ids"].index(x.inst_id)
            if x.cls_id == 6:  # SPD's body-centred mug label: the reader recovers the map's pose
                assert x.source == "recovered"
            else:
                assert x.source == "label"
                np.testing.assert_allclose(x.R, lab["rotations"][j], atol=1e-6)
                np.testing.assert_allclose(x.t, lab["translations"][j], atol=1e-6)
