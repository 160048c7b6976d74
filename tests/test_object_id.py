"""The KITTI-MOTS object id (class_id * 1000 + track_id): one encoder and one decoder, beside the
MOTS writer, used by every reader of the id maps."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from vis_annotate.writers.mots import OBJECT_ID_BASE, object_id, split_object_id

ROOT = Path(__file__).resolve().parents[1]


def test_the_id_is_kitti_mots_class_times_1000_plus_track():
    # KITTI-MOTS devkit: "obj_id = class_id * 1000 + instance_id"; car 1, pedestrian 2.
    assert object_id(1, 5) == 1005 and object_id(2, 999) == 2999
    assert split_object_id(1005) == (1, 5) and split_object_id(2999) == (2, 999)
    with pytest.raises(ValueError, match="track id 1000"):
        object_id(1, 1000)


def test_an_id_map_decodes_to_the_class_and_track_of_every_pixel():
    rng = np.random.default_rng(0)
    classes = rng.integers(1, 3, (6, 9))
    tracks = rng.integers(1, OBJECT_ID_BASE, (6, 9))
    ids = np.vectorize(object_id)(classes, tracks).astype(np.uint16)
    ids[0, :4] = 0  # background
    got_classes, got_tracks = split_object_id(ids)
    assert got_classes.shape == got_tracks.shape == ids.shape
    np.testing.assert_array_equal(got_classes[ids > 0], classes[ids > 0])
    np.testing.assert_array_equal(got_tracks[ids > 0], tracks[ids > 0])
    assert not got_classes[0, :4].any() and not got_tracks[0, :4].any()


def test_no_module_decodes_the_id_inline():
    inline = re.compile(r"(%|//)\s*1000\b")
    found = [
        f"{path.relative_to(ROOT)}:{n}"
        for package in ("vis_annotate", "insta_dm")
        for path in sorted((ROOT / package).rglob("*.py"))
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if inline.search(line.split("#")[0])
    ]
    assert found == []
