"""COCO RLE: the vectorised reading of compressed counts gives the runs the exact loop gives, and
rejects what it rejects with the same message."""

from __future__ import annotations

import re

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from vis_annotate import rle
from vis_annotate.rle import _compressed_runs, _compressed_runs_exact


def random_mask(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A mask of a few boxes, some pixels flipped: long and short runs, both run orders."""
    mask = np.zeros((h, w), bool)
    for _ in range(rng.integers(0, 4)):
        y0, x0 = rng.integers(0, h), rng.integers(0, w)
        mask[y0 : y0 + rng.integers(1, h), x0 : x0 + rng.integers(1, w)] = True
    flips = rng.random((h, w)) < rng.choice([0.0, 0.01, 0.5])
    return mask ^ flips


@pytest.mark.parametrize("seed", range(40))
def test_compressed_counts_read_as_the_exact_loop_and_pycocotools_read_them(seed):
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(1, 300)), int(rng.integers(1, 300))
    mask = random_mask(rng, h, w)
    encoded = rle.encode(mask)
    counts = encoded["counts"].encode("ascii")
    runs = _compressed_runs(counts)
    assert runs == _compressed_runs_exact(counts)
    assert sum(runs) == h * w
    assert np.array_equal(rle.decode(encoded), mask)
    assert np.array_equal(rle.decode(rle.encode_uncompressed(mask)), mask)
    # the uncompressed form of the same mask holds the same runs
    assert runs == rle.encode_uncompressed(mask)["counts"]


@pytest.mark.parametrize(
    "counts",
    [b"", b"0", b"1", b"o", b"P", b"`0", b"0000", b"oooooooooooooooooooo0", b"?", b"04ooo", b"\x7f1", b"zz~", b"p"],
)
def test_hand_made_counts_read_or_fail_as_the_exact_loop(counts):
    try:
        expected = _compressed_runs_exact(counts)
    except ValueError as e:
        with pytest.raises(ValueError, match=re.escape(str(e))):
            _compressed_runs(counts)
    else:
        assert _compressed_runs(counts) == expected


def test_random_characters_read_or_fail_as_the_exact_loop():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        counts = bytes(rng.integers(40, 120, size=int(rng.integers(0, 30))).astype(np.uint8))
        try:
            expected = _compressed_runs_exact(counts)
        except ValueError as e:
            with pytest.raises(ValueError, match=re.escape(str(e))):
                _compressed_runs(counts)
        else:
            assert _compressed_runs(counts) == expected, counts


def test_a_run_too_long_for_int64_is_read_exactly():
    counts = b"o" * 20 + b"0"  # one run of 21 groups: 105 bits
    assert _compressed_runs(counts) == _compressed_runs_exact(counts)
    assert _compressed_runs(counts) == [2**100 - 1]


def test_uncompressed_counts_of_numpy_ints_are_read_and_bools_are_not():
    assert rle.runs({"size": [2, 2], "counts": [np.int64(1), 3]}) == ((2, 2), [1, 3])
    with pytest.raises(ValueError, match="a list of integers"):
        rle.runs({"size": [2, 2], "counts": [True, 3]})


def test_decode_matches_pycocotools_on_a_frame_sized_mask():
    rng = np.random.default_rng(3)
    mask = random_mask(rng, 256, 832)
    encoded = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    assert np.array_equal(rle.decode(encoded), mask_utils.decode(encoded).astype(bool))
