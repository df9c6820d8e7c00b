"""OUT's store: whole-or-absent writes, what a killed write leaves, keys as manifests name them."""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest

from wsvdcurate.out import LocalStore


def test_a_failed_write_leaves_neither_the_file_nor_a_temporary(tmp_path):
    store = LocalStore(tmp_path / "out")
    key = store.frame_key("abc", 3, 12, "exr")
    store.put_exr(key, {"disparity": np.ones((4, 6), np.float32)}, {"wsvd:frame": 12})
    before = store.read_exr(key)[0]["disparity"]
    with pytest.raises(KeyError):  # an unknown pixel type: OpenImageIO never opens the file
        store.put_exr(key, {"disparity": np.zeros((4, 6), np.float32)}, {}, "zip", "int8")
    assert np.array_equal(store.read_exr(key)[0]["disparity"], before)  # the old one stands
    assert not list(store.path().rglob(".*.tmp*"))
    with pytest.raises(cv2.error):  # OpenCV refuses an empty image
        store.put_image(store.frame_key("abc", 3, 12, "jpg"), np.zeros((0, 0, 3), np.uint8))
    assert not store.exists(store.frame_key("abc", 3, 12, "jpg"))
    assert not list(store.path().rglob(".*.tmp*"))


def test_a_killed_runs_temporaries_are_swept_and_finished_files_kept(tmp_path):
    store = LocalStore(tmp_path)
    store.write_json(store.manifest_key("abc"), {"done": True})
    left = store.path(store.shot_key("abc", 0)) / ".0000001.tmp123-abcdef.exr"
    left.parent.mkdir(parents=True)
    left.write_bytes(b"half an EXR")
    store.sweep_temporaries()
    assert not left.exists()
    assert store.read_json(store.manifest_key("abc")) == {"done": True}


def test_a_store_travels_to_a_worker_as_its_root(tmp_path):
    store = LocalStore(tmp_path / "out")
    copy = pickle.loads(pickle.dumps(store))
    assert copy == store and copy.path("index.json") == tmp_path / "out" / "index.json"


def test_keys_are_the_paths_a_manifest_names(tmp_path):
    store = LocalStore(tmp_path)
    assert store.frame_key("a3d3f4cd4ac72682", 1, 42, "jpg") == \
        "frames/a3d3f4cd4ac72682/shot_0001/0000042.jpg"
    assert store.frame_key("a3d3f4cd4ac72682", 1, 42, "flow.exr") == \
        "frames/a3d3f4cd4ac72682/shot_0001/0000042_flow.exr"
    frame = store.path("frames/a3d3f4cd4ac72682/shot_0001/0000042.jpg")
    assert store.key_of(frame) == "frames/a3d3f4cd4ac72682/shot_0001/0000042.jpg"
    assert LocalStore.frame_owner(frame) == (store, "a3d3f4cd4ac72682")
    assert store.key_of(tmp_path.parent / "elsewhere.jpg") is None
