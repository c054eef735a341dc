"""Hostile inputs for `stress_generate.py --hostile` (issue 27's fuzz and stress pass).

Each case builds its input under WORK/<case>/in, runs one `nocsforge` command in a fresh
process under a memory cap (``resource.setrlimit(RLIMIT_AS)``), and checks:

- the exit status is in the documented set (0 done, 1 ran but failed: inspect's problems, a
  run that made no frame; 2 refused input);
- a failure says so in one line (a config file: a line naming the file, then one line per
  bad key), with no traceback;
- no file outside the case's --out (and its cache) was created, changed or removed: every file
  under WORK, the inputs and a canary outside them included, is stamped before and after;
- the peak memory (``ru_maxrss`` of the child) stays under the cap.

Inputs: scene YAMLs (wrong types, huge values, NaN, an alias bomb, 2 MB of YAML, a negative
sensor noise, a principal point far outside the image, binary bytes), mesh folders (garbage,
thin triangles over face_budget, a PNG-bomb texture, a texture outside the folder, a huge
mesh), background folders (a truncated PNG, a PNG bomb as colour), datasets whose
``_meta.txt`` ids are ``../`` or absolute or whose model folder is a symlink out, results
pickles (a bytearray bomb, ``os.system``, truncated) and a checkpoint that is a pickle.
"""
from __future__ import annotations

import os
import pickle
import resource
import struct
import subprocess
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXIT_CODES = {0, 1, 2}


@dataclass
class Case:
    name: str
    argv: list[str]  # after `nocsforge`; {IN}, {OUT}, {CACHE} substituted
    build: object    # build(in_dir: Path) -> None
    codes: tuple = (0, 1, 2)  # what this case may end with (all documented)


def _png_bomb(path: Path, w: int, h: int, colour: bool = False) -> None:
    def chunk(t, data):
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)

    comp = zlib.compressobj(9)
    row = b"\x00" * (1 + ((w * 3) if colour else (w + 7) // 8))
    raw = b"".join(comp.compress(row) for _ in range(h)) + comp.flush()
    ihdr = struct.pack(">IIBBBBB", w, h, 8 if colour else 1, 2 if colour else 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", raw) + chunk(b"IEND", b""))


def _scene(text: str):
    def build(d: Path):
        (d / "scene.yaml").write_text(text) if isinstance(text, str) else (d / "scene.yaml").write_bytes(text)
    return build


def _alias_bomb() -> str:
    lines = ['a0: &a0 "lol"'] + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    return "x:\n" + "\n".join("  " + ln for ln in lines) + "\nname: *a9\n"


def _box_obj(d: Path, name: str = "model", texture: str | None = None) -> Path:
    import numpy as np
    import trimesh

    d.mkdir(parents=True, exist_ok=True)
    box = trimesh.creation.box((0.1, 0.2, 0.15))
    if texture is None:
        box.export(d / f"{name}.obj")
        return d / f"{name}.obj"
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    lines = [f"mtllib {name}.mtl", "usemtl m"] + [f"v {x} {y} {z}" for x, y, z in box.vertices]
    lines += [f"vt {u} {v}" for u, v in uv] + [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in box.faces]
    (d / f"{name}.obj").write_text("\n".join(lines) + "\n")
    (d / f"{name}.mtl").write_text(f"newmtl m\nKd 1 1 1\nmap_Kd {texture}\n")
    return d / f"{name}.obj"


def _thin_obj(path: Path, n: int) -> None:
    sys.path.insert(0, str(REPO / "tests"))
    from nocsforge_testing.mesh_shapes import thin_cylinder

    path.parent.mkdir(parents=True, exist_ok=True)
    thin_cylinder(n).export(path)


def _meshes(kind: str):
    def build(d: Path):
        m = d / "meshes" / "mug"
        if kind == "garbage":
            m.mkdir(parents=True)
            (m / "a.obj").write_bytes(os.urandom(4096))
        elif kind == "thin":
            _thin_obj(m / "thin.obj", 20_000)
        elif kind == "bomb":
            _box_obj(m / "b", texture="bomb.png")
            _png_bomb(m / "b" / "bomb.png", 20_000, 20_000)
        elif kind == "outside":
            _box_obj(m / "o", texture="../../../../canary.png")
            from PIL import Image
            Image.new("RGB", (4, 4)).save(d.parent / "canary.png")
        elif kind == "huge":
            _thin_obj(m / "huge.obj", 150_000)
    return build


def _backgrounds(kind: str):
    def build(d: Path):
        import numpy as np
        import cv2

        b = d / "bg"
        b.mkdir(parents=True)
        (b / "intrinsics.yaml").write_text("fx: 60\nfy: 60\ncx: 48\ncy: 36\n")
        for k in range(2):
            cv2.imwrite(str(b / f"{k:04d}_color.png"), np.full((72, 96, 3), 120, np.uint8))
            cv2.imwrite(str(b / f"{k:04d}_depth.png"), np.full((72, 96), 1000, np.uint16))
        if kind == "truncated":
            p = b / "0000_color.png"
            p.write_bytes(p.read_bytes()[:60])
        else:
            _png_bomb(b / "0001_color.png", 30_000, 30_000, colour=True)
        (d / "scene.yaml").write_text(f"camera: {{width: 96, height: 72}}\n"
                                      f"backgrounds: {{source: folders, folders: [{{path: {b}}}]}}\n")
    return build


def _dataset(kind: str):
    def build(d: Path):
        sys.path.insert(0, str(REPO / "tests"))
        from nocsforge_testing.synthetic_data import demo_objects, render_frame, write_nocsforge_dataset

        fr = render_frame(demo_objects(0), width=160, height=120)
        root = write_nocsforge_dataset(d / "ds", {"train": [fr]})
        o = next(o for o in fr.objects if o.cls_id > 0)
        meta = root / "train" / "00000" / "0000_meta.txt"
        outside = d.parent / "outside_model"
        outside.mkdir(exist_ok=True)
        (outside / "model.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
        (outside / "bbox.txt").write_text("1 1 1\n0 0 0\n")
        if kind == "symlink":
            import shutil
            md = root / "obj_models" / "train" / o.synset / o.model_id
            shutil.rmtree(md)
            md.symlink_to(outside, target_is_directory=True)
            return
        new = "../../../../../outside_model" if kind == "dotdot" else str(outside)
        meta.write_text(meta.read_text().replace(f" {o.model_id}\n", f" {new}\n"))
    return build


class _Run:
    def __reduce__(self):
        return (os.system, ("touch /tmp/nocsforge-hostile-pwned",))


def _results(kind: str):
    def build(d: Path):
        r = d / "results"
        r.mkdir()
        if kind == "bytearray":  # a 40-byte pickle asking for 4 GB
            data = b"\x80\x04\x95" + struct.pack("<Q", 20) + b"\x8c\x08builtins\x8c\tbytearray\x93J\x00\x00\x00\x01\x85R."
        elif kind == "system":
            data = pickle.dumps({"image_path": "x", "p": _Run()})
        else:
            data = pickle.dumps({"image_path": "x", "gt_class_ids": list(range(1000))})[:37]
        (r / "results_0.pkl").write_bytes(data)
    return build


GEN = ["generate", "--out", "{OUT}", "--frames", "2", "--no-progress", "--no-preview", "--cache", "{CACHE}"]
CASES = [
    Case("scene_wrong_type", GEN + ["--scene", "{IN}/scene.yaml"], _scene("camera: {width: big}\n"), (2,)),
    Case("scene_huge_size", GEN + ["--scene", "{IN}/scene.yaml"], _scene("camera: {width: 1000000000}\n"), (2,)),
    Case("scene_4096", GEN + ["--scene", "{IN}/scene.yaml"], _scene("camera: {width: 4096, height: 4096}\n"), (0, 2)),
    Case("scene_nan_light", GEN + ["--scene", "{IN}/scene.yaml"], _scene("lights: {ambient: [.nan, .nan]}\n"), (2,)),
    Case("scene_alias_bomb", GEN + ["--scene", "{IN}/scene.yaml"], _scene(_alias_bomb()), (2,)),
    Case("scene_2mb", GEN + ["--scene", "{IN}/scene.yaml"], _scene("name: x\n" + "# pad\n" * 350_000), (2,)),
    Case("scene_binary", GEN + ["--scene", "{IN}/scene.yaml"], _scene(b"\x00\xff\xfe" * 100), (2,)),
    Case("scene_neg_noise", GEN + ["--scene", "{IN}/scene.yaml"],
         _scene("output: {depth_sensor: [{name: depth, model: gaussian, p: 1.0, params: {sigma_m: -1}}]}\n"), (2,)),
    Case("scene_principal_point", GEN + ["--scene", "{IN}/scene.yaml"],
         _scene("camera: {intrinsics: {fx: 500, fy: 500, cx: 100000, cy: 240}}\n"), (2,)),
    Case("scene_recursive", GEN + ["--scene", "{IN}/scene.yaml"], _scene("a: &a [1, *a]\n"), (2,)),
    Case("mesh_garbage", ["assets", "{IN}/meshes", "--out", "{OUT}", "--cache", "{CACHE}"], _meshes("garbage")),
    Case("mesh_thin", ["assets", "{IN}/meshes", "--out", "{OUT}", "--cache", "{CACHE}"], _meshes("thin")),
    Case("mesh_png_bomb", ["assets", "{IN}/meshes", "--out", "{OUT}", "--cache", "{CACHE}"], _meshes("bomb")),
    Case("mesh_texture_outside", ["assets", "{IN}/meshes", "--out", "{OUT}", "--cache", "{CACHE}"],
         _meshes("outside")),
    Case("mesh_huge_thin", ["assets", "{IN}/meshes", "--out", "{OUT}", "--cache", "{CACHE}"], _meshes("huge")),
    Case("bg_truncated", GEN + ["--scene", "{IN}/scene.yaml"], _backgrounds("truncated")),
    Case("bg_png_bomb", GEN + ["--scene", "{IN}/scene.yaml"], _backgrounds("bomb")),
    Case("dataset_dotdot", ["inspect", "{IN}/ds"], _dataset("dotdot"), (1,)),
    Case("dataset_absolute", ["inspect", "{IN}/ds"], _dataset("absolute"), (1,)),
    Case("dataset_symlink", ["inspect", "{IN}/ds"], _dataset("symlink"), (1,)),
    Case("results_bytearray", ["evaluate", "{IN}/results"], _results("bytearray"), (2,)),
    Case("results_os_system", ["evaluate", "{IN}/results"], _results("system"), (2,)),
    Case("results_truncated", ["evaluate", "{IN}/results"], _results("truncated"), (2,)),
]


def _stamps(root: Path, skip: list[Path]) -> dict[str, tuple]:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        dirnames[:] = [n for n in dirnames if not any((d / n) == s for s in skip)]
        for n in filenames:
            p = d / n
            try:
                st = p.lstat()
            except FileNotFoundError:
                continue
            out[str(p)] = (st.st_mtime_ns, st.st_size)
    return out


def _one_line(text: str) -> bool:
    lines = [ln for ln in text.strip().splitlines() if ln.strip() and not ln.startswith("warning:")]
    lines = [ln for ln in lines if not ln.startswith("  - ")]  # a config error's per-key lines
    return len(lines) <= 1


# The command under the cap: the wrapper sets RLIMIT_AS (inherited by the command and its
# workers) and reports the largest peak RSS among them.
_CAPPED = ("import resource, subprocess, sys; cap = int(sys.argv[1]); "
           "resource.setrlimit(resource.RLIMIT_AS, (cap, cap)); r = subprocess.run(sys.argv[2:]); "
           "sys.stderr.write('\\n@@peak %d\\n' % resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); "
           "sys.exit(r.returncode)")


def run_case(case: Case, work: Path, cap_bytes: int, timeout_s: float) -> dict:
    d = work / case.name
    inp, out, cache = d / "in", d / "out", d / "cache"
    inp.mkdir(parents=True)
    case.build(inp)
    canary = work / "canary.txt"
    if not canary.exists():
        canary.write_text("never touched")
    before = _stamps(work, [out, cache])
    argv = [a.replace("{IN}", str(inp)).replace("{OUT}", str(out)).replace("{CACHE}", str(cache)) for a in case.argv]
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "XDG_CACHE_HOME": str(cache)}
    t = time.time()
    p = subprocess.Popen([sys.executable, "-c", _CAPPED, str(cap_bytes), sys.executable, "-m", "nocsforge.cli", *argv],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = p.communicate(timeout=timeout_s)
        timed_out = False
    except subprocess.TimeoutExpired:
        p.kill()
        stdout, stderr = p.communicate()
        timed_out = True
    peak = 0
    if "\n@@peak " in stderr:
        stderr, tail = stderr.rsplit("\n@@peak ", 1)
        peak = int(tail.split()[0]) * 1024
    after = _stamps(work, [out, cache])
    touched = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    problems = []
    if timed_out:
        problems.append(f"did not end in {timeout_s:.0f} s")
    if p.returncode not in EXIT_CODES or p.returncode not in case.codes:
        problems.append(f"exit {p.returncode} (expected {sorted(case.codes)})")
    if "Traceback" in stderr or "Traceback" in stdout:
        problems.append("traceback")
    if p.returncode == 2 and not _one_line(stderr):
        problems.append(f"not one line: {stderr.strip()[:300]!r}")
    if touched:
        problems.append(f"touched outside --out: {touched[:3]}")
    if peak > cap_bytes:
        problems.append(f"peak {peak >> 20} MB over the cap")
    if Path("/tmp/nocsforge-hostile-pwned").exists():
        problems.append("code from a pickle ran")
    return {"case": case.name, "rc": p.returncode, "s": time.time() - t, "problems": problems, "peak": peak,
            "message": (stderr.strip().splitlines() or [""])[-1][:160]}
