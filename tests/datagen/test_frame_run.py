"""The frame run's typed values: the generate job every worker gets, and the one skip type
(frames, mesh files, background files) with the messages and counted keys it always had."""
from __future__ import annotations

import dataclasses
import pickle
from pathlib import Path

import pytest

from datagen.config import load_scene
from datagen.job import GenerateJob
from nocsforge_core.skips import BG_SKIP_REASONS, MESH_SKIP_REASONS, Skipped


def test_a_generate_job_is_frozen_and_travels_whole():
    job = GenerateJob(load_scene(), 7, Path("/tmp/out"), "/tmp/cache", "camera25", True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        job.seed = 8
    again = pickle.loads(pickle.dumps(job))  # as a spawned worker process receives it
    assert again == job and again.scene == job.scene and again.layout == "camera25" and again.float_maps


def test_frame_skips_read_as_before():
    err = Skipped("no_plane", "bg-3: no plane")
    assert (err.kind, err.reason, err.detail, err.path) == ("frame", "no_plane", "bg-3: no plane", None)
    assert str(err) == "no_plane: bg-3: no plane" and str(Skipped("nothing_visible")) == "nothing_visible"
    assert err.as_frame() is err


def test_file_skips_read_as_before_and_count_under_their_kind():
    mesh = Skipped.mesh("too_many_faces", Path("/m/a.obj"), "320 faces > max_faces=100")
    assert (mesh.kind, mesh.reason, mesh.path) == ("mesh", "too_many_faces", "/m/a.obj")
    assert str(mesh) == "skipped mesh /m/a.obj: too_many_faces (320 faces > max_faces=100)"
    bg = Skipped.background("no_valid_depth", "/b/0_depth.png")
    assert str(bg) == "skipped background /b/0_depth.png: no_valid_depth"
    # met while a frame is made: the frame's counted key and detail
    frame = mesh.as_frame()
    assert (frame.kind, frame.reason, frame.detail) == ("frame", "mesh_too_many_faces",
                                                        "/m/a.obj: 320 faces > max_faces=100")
    assert bg.as_frame().reason == "background_no_valid_depth"


def test_file_skip_reasons_are_checked():
    for reason in MESH_SKIP_REASONS:
        Skipped.mesh(reason, "x.obj")
    for reason in BG_SKIP_REASONS:
        Skipped.background(reason, "x.png")
    with pytest.raises(ValueError, match=r"unknown skip reason 'nope'; expected one of \('unreadable', 'empty'"):
        Skipped.mesh("nope", "x.obj")
    with pytest.raises(ValueError, match=r"unknown skip reason 'empty'; expected one of \('unreadable', 'size_mismatch'"):
        Skipped.background("empty", "x.png")
    with pytest.raises(ValueError, match="unknown skip kind"):
        Skipped("unreadable", kind="texture")


def test_skips_pickle_with_their_fields():
    for err in (Skipped("no_plane", "d"), Skipped.mesh("flat", "/m/a.obj", "thin"), Skipped.background("unreadable", "/b")):
        again = pickle.loads(pickle.dumps(err))
        assert (again.kind, again.reason, again.detail, again.path, str(again)) == (
            err.kind, err.reason, err.detail, err.path, str(err))
