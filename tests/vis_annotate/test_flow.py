"""Optical flow, mask warping and the forward-backward occlusion check."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
from model_weights import save_raft_small

from vis_annotate.flow import DISFlow, RaftFlow, build_flow, warp_backward, warp_masks
from vis_annotate.flow.occlusion import non_occluded
from vis_annotate.masks import BoxedMask


def texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    g = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 2.0)
    g = cv2.normalize(g, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return np.dstack([g, g[::-1], g[:, ::-1]])


def translate(img: np.ndarray, dx: int, dy: int) -> np.ndarray:
    return np.roll(img, (dy, dx), axis=(0, 1))


@pytest.mark.parametrize("preset", ["ultrafast", "fast", "medium"])
def test_dis_recovers_a_translation(preset):
    a = texture(128, 192)
    b = translate(a, 5, -3)
    fwd, bwd = DISFlow(preset).pair(a, b)
    assert fwd.shape == (128, 192, 2) and fwd.dtype == np.float32
    inner = (slice(16, -16), slice(16, -16))
    np.testing.assert_allclose(np.median(fwd[inner].reshape(-1, 2), axis=0), [5, -3], atol=0.25)
    np.testing.assert_allclose(np.median(bwd[inner].reshape(-1, 2), axis=0), [-5, 3], atol=0.25)


# Frame sizes DIS kills the process on (12x64) or raises cv2.error on (31x832 with ultrafast and
# fast, 4x6 with every preset) unless they are padded, and two it always handled; the tolerance of
# the translation each recovers (a 4x6 frame has too little texture for better than half a pixel).
SMALL_FRAMES = {(16, 40): 0.1, (31, 64): 0.1, (12, 64): 0.25, (31, 832): 0.25, (4, 6): 0.5}

# Runs in a child process, so that a crash fails the test instead of killing the test run.
_SMALL_DIS = """
import sys
import numpy as np
from vis_annotate.flow import DISFlow
pairs = np.load(sys.argv[2])
flows = {}
for key in sorted(pairs.files):
    if key.startswith("a"):
        flows["f" + key[1:]], flows["b" + key[1:]] = DISFlow(sys.argv[1]).pair(pairs[key], pairs["b" + key[1:]])
np.savez(sys.argv[3], **flows)
"""


@pytest.mark.parametrize("preset", ["ultrafast", "fast", "medium"])
def test_dis_pads_frames_of_under_32_rows_or_columns(preset, tmp_path):
    big = texture(64, 900)
    pairs = {}
    for i, (h, w) in enumerate(SMALL_FRAMES):  # the second frame sees the scene 2 px right, 1 px up
        pairs[f"a{i}"], pairs[f"b{i}"] = big[8 : 8 + h, 8 : 8 + w], big[9 : 9 + h, 6 : 6 + w]
    np.savez(tmp_path / "pairs.npz", **pairs)
    child = subprocess.run(
        [sys.executable, "-c", _SMALL_DIS, preset, tmp_path / "pairs.npz", tmp_path / "flows.npz"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert child.returncode == 0, f"DIS {preset} exited with {child.returncode}: {child.stderr[-2000:]}"
    flows = np.load(tmp_path / "flows.npz")
    for i, ((h, w), atol) in enumerate(SMALL_FRAMES.items()):
        fwd, bwd = flows[f"f{i}"], flows[f"b{i}"]
        assert fwd.shape == bwd.shape == (h, w, 2) and fwd.dtype == np.float32, (h, w)
        assert np.isfinite(fwd).all() and np.isfinite(bwd).all(), (h, w)
        np.testing.assert_allclose(np.median(fwd.reshape(-1, 2), axis=0), [2, -1], atol=atol, err_msg=f"{h}x{w}")
        np.testing.assert_allclose(np.median(bwd.reshape(-1, 2), axis=0), [-2, 1], atol=atol, err_msg=f"{h}x{w}")


def test_unknown_methods_are_errors():
    with pytest.raises(ValueError, match="DIS preset"):
        DISFlow("slow")
    with pytest.raises(ValueError, match="flow method"):
        build_flow("farneback")


def test_dis_flow_survives_pickling():
    import pickle

    dis = pickle.loads(pickle.dumps(DISFlow("fast")))
    a = texture(64, 64)
    assert dis(a, a).shape == (64, 64, 2)


@pytest.mark.parametrize("threads", [1, None])
def test_dis_pair_on_two_threads_gives_the_flows_of_one_instance_in_turn(threads):
    """The backward flow on its own thread and DIS instance is the flow one instance gives
    after the forward one, on one OpenCV thread (as a run has it) and on OpenCV's pool."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(threads if threads is not None else before)
    try:
        frames = [texture(96, 160, seed) for seed in range(4)]
        dis, reference = DISFlow("medium"), cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        for a, b in zip(frames, frames[1:]):
            g1, g2 = (cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in (a, b))
            fwd, bwd = dis.pair(a, b)
            np.testing.assert_array_equal(fwd, reference.calc(g1, g2, None))
            np.testing.assert_array_equal(bwd, reference.calc(g2, g1, None))
            assert fwd.flags.c_contiguous and bwd.flags.c_contiguous
    finally:
        cv2.setNumThreads(before)


def test_dis_pair_waits_for_the_backward_flow_when_the_forward_one_fails(monkeypatch):
    from vis_annotate.flow import methods

    dis = DISFlow("fast")
    a = texture(64, 64)
    dis.pair(a, a)  # the backward thread exists
    backward_done = []

    def calc(d, g1, g2):
        if d is dis._dis:
            raise cv2.error("forward failed")
        backward_done.append(True)
        return np.zeros((*g1.shape, 2), np.float32)

    monkeypatch.setattr(methods, "_dis_calc", calc)
    with pytest.raises(cv2.error, match="forward failed"):
        dis.pair(a, a)
    assert backward_done == [True]


def _pair_in_child(dis, a, queue) -> None:
    queue.put(dis.pair(a, a)[1])


@pytest.mark.skipif(sys.platform == "win32", reason="no fork")
def test_dis_pair_works_in_a_forked_child_after_use_in_the_parent():
    import multiprocessing

    dis = DISFlow("fast")
    a = texture(64, 64)
    _, bwd = dis.pair(a, a)  # the parent's backward thread exists; a forked child has none
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_pair_in_child, args=(dis, a, queue))
    child.start()
    try:
        np.testing.assert_array_equal(queue.get(timeout=60), bwd)
    finally:
        child.join(timeout=10)
        if child.is_alive():
            child.kill()


def test_dis_pair_survives_pickling_after_use():
    import pickle

    dis = DISFlow("fast")
    a = texture(64, 64)
    fwd, bwd = dis.pair(a, a)
    again = pickle.loads(pickle.dumps(dis))
    np.testing.assert_array_equal(again.pair(a, a)[1], bwd)


def _non_occluded_before(flow, flow_back, rule):
    """The check as written before 2026-12-24 (warp, then every term a temporary of its own)."""
    h, w = flow.shape[:2]
    b_w = warp_backward(flow_back, flow)
    xs = np.arange(w, dtype=np.float32)[None, :] + flow[..., 0]
    ys = np.arange(h, dtype=np.float32)[:, None] + flow[..., 1]
    inside = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
    s = flow + b_w
    diff_sq = s[..., 0] ** 2 + s[..., 1] ** 2
    f_sq = flow[..., 0] ** 2 + flow[..., 1] ** 2
    if rule == "instadm":
        return (diff_sq < np.maximum(0.0025 * f_sq, 9.0)) & inside
    return (diff_sq <= 0.01 * (f_sq + b_w[..., 0] ** 2 + b_w[..., 1] ** 2) + 0.5) & inside


@pytest.mark.parametrize("rule", ["instadm", "unflow"])
@pytest.mark.parametrize("seed", range(3))
def test_occlusion_gives_the_masks_it_gave_before_its_rewrite(rule, seed):
    rng = np.random.default_rng(seed)
    f = cv2.GaussianBlur((rng.normal(size=(64, 96, 2)) * 6).astype(np.float32), (0, 0), 3)
    b = -f + rng.normal(scale=[0.5, 2, 4][seed], size=f.shape).astype(np.float32)
    keep = b.copy()
    valid = non_occluded(f, b, rule)
    np.testing.assert_array_equal(valid, _non_occluded_before(f, b, rule))
    assert 0 < valid.mean() < 1 or seed == 0
    np.testing.assert_array_equal(b, keep)  # the flows are left as they were


def test_warp_backward_samples_at_x_plus_flow():
    img = np.arange(20 * 30, dtype=np.float32).reshape(20, 30)
    flow = np.zeros((20, 30, 2), np.float32)
    flow[..., 0] = 2.0  # every pixel sampled two columns to the right
    out = warp_backward(img, flow)
    np.testing.assert_array_equal(out[:, :28], img[:, 2:])
    assert (out[:, 28:] == 0).all()


def test_warp_masks_moves_masks_by_the_flow_and_stays_binary():
    m = np.zeros((40, 60), bool)
    m[10:20, 10:30] = True
    back = np.zeros((40, 60, 2), np.float32)
    back[..., 0], back[..., 1] = -4.0, -2.0  # frame t+1 -> t: content moved by (+4, +2)
    (out,) = warp_masks([BoxedMask.of(m)], back)
    expected = np.zeros_like(m)
    expected[12:22, 14:34] = True
    assert out.box == (12, 22, 14, 34)
    np.testing.assert_array_equal(out.full(), expected)


def test_warp_masks_equals_warping_the_full_frame():
    # The crop is sampled in its own coordinates: the result must be the full-frame warp's, bit for bit.
    rng = np.random.default_rng(0)
    h, w = 48, 64
    m = np.zeros((h, w), bool)
    m[5:30, 8:40] = rng.random((25, 32)) < 0.7
    back = cv2.GaussianBlur(rng.normal(0, 4, (h, w, 2)).astype(np.float32), (0, 0), 3)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    full = cv2.remap(m.astype(np.float32), xs + back[..., 0], ys + back[..., 1], cv2.INTER_LINEAR) > 0.5
    (out,) = warp_masks([BoxedMask.of(m)], back)
    np.testing.assert_array_equal(out.full(), full)
    assert warp_masks([], back) == []


@pytest.mark.parametrize("rule", ["instadm", "unflow"])
def test_translation_is_consistent_except_where_it_leaves_the_image(rule):
    h, w = 30, 40
    f = np.zeros((h, w, 2), np.float32)
    f[..., 0] = 6.0
    b = -f
    valid = non_occluded(f, b, rule)
    assert valid[:, : w - 6].all()
    assert not valid[:, w - 5 :].any()


@pytest.mark.parametrize("rule", ["instadm", "unflow"])
def test_background_covered_by_a_moving_square_is_occluded(rule):
    # A square moves 10 px right over a static background: in frame 1 the background just right
    # of the square is covered in frame 2, so it is occluded; the square itself is not.
    h, w = 40, 60
    f = np.zeros((h, w, 2), np.float32)
    f[10:20, 10:20, 0] = 10.0
    b = np.zeros((h, w, 2), np.float32)
    b[10:20, 20:30, 0] = -10.0
    valid = non_occluded(f, b, rule)
    assert valid[10:20, 10:20].all()
    assert not valid[10:20, 20:30].any()
    assert valid[25:, :].all()


def test_occlusion_rejects_bad_shapes_and_rules():
    f = np.zeros((4, 5, 2), np.float32)
    with pytest.raises(ValueError, match="rule"):
        non_occluded(f, f, "fb")
    with pytest.raises(ValueError, match=r"\[H, W, 2\]"):
        non_occluded(f, np.zeros((4, 6, 2), np.float32))


@pytest.fixture(scope="module")
def raft_weights(tmp_path_factory):
    return save_raft_small(tmp_path_factory.mktemp("weights") / "raft_small.pth")


@pytest.fixture(scope="module")
def raft(raft_weights):
    # A file wins over the preset's weights name (the kitti preset names raft_large weights).
    return RaftFlow(raft_weights, model="raft_small", weights_name="C_T_SKHT_K_V2", iters=2, device="cpu")


@pytest.mark.parametrize("size, padded", [((130, 141), (136, 144)), ((60, 75), (128, 128))])
def test_raft_pads_sides_to_a_multiple_of_8_and_crops_the_flow_back(raft, size, padded):
    # Frames run padded by replicating the last row and column, to sides divisible by 8 and at least
    # 128 px: their flows are those of the frames padded beforehand (which need no padding), cropped.
    (h, w), (ph, pw) = size, padded
    a = texture(h, w)
    b = translate(a, 2, 1)
    fwd, bwd = raft.pair(a, b)
    assert fwd.shape == bwd.shape == (h, w, 2) and fwd.dtype == np.float32
    pad = ((0, ph - h), (0, pw - w), (0, 0))
    padded_fwd, padded_bwd = raft.pair(np.pad(a, pad, mode="edge"), np.pad(b, pad, mode="edge"))
    np.testing.assert_allclose(fwd, padded_fwd[:h, :w], atol=1e-4)
    np.testing.assert_allclose(bwd, padded_bwd[:h, :w], atol=1e-4)
    np.testing.assert_allclose(raft(a, b), fwd, atol=1e-4)


def test_raft_on_a_batch_gives_what_it_gives_one_pair_at_a_time(raft):
    # Tolerance 1e-3 px: a batch may pick other convolution kernels, rounding differently.
    frames = [texture(128, 136, seed) for seed in range(3)]
    batched = raft.pairs(frames[:2], frames[1:])
    assert len(batched) == 2
    for (fwd, bwd), (a, b) in zip(batched, zip(frames[:2], frames[1:])):
        one_fwd, one_bwd = raft.pair(a, b)
        assert np.abs(one_fwd).max() > 0.1  # not a trivial flow
        np.testing.assert_allclose(fwd, one_fwd, atol=1e-3)
        np.testing.assert_allclose(bwd, one_bwd, atol=1e-3)
    assert raft.pairs([], []) == []


def test_raft_describes_what_produces_its_flows(raft, raft_weights):
    import hashlib

    sha = hashlib.sha256(raft_weights.read_bytes()).hexdigest()[:12]
    assert raft.describe() == {
        "method": "raft",
        "model": "raft_small",
        "weights": {"file": "raft_small.pth", "sha256": sha},
        "iterations": 2,
        "device": "cpu",
        "dtype": "float32",
    }


def test_dis_on_a_batch_gives_what_it_gives_one_pair_at_a_time():
    frames = [texture(128, 160, seed) for seed in range(3)]
    one = DISFlow("fast")
    for (fwd, bwd), (a, b) in zip(DISFlow("fast").pairs(frames[:2], frames[1:]), zip(frames[:2], frames[1:])):
        one_fwd, one_bwd = one.pair(a, b)
        np.testing.assert_array_equal(fwd, one_fwd)
        np.testing.assert_array_equal(bwd, one_bwd)


def test_raft_without_weights_says_where_to_put_them(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="never downloaded"):
        RaftFlow(model="raft_small")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        RaftFlow(tmp_path / "missing.pth")
    with pytest.raises(ValueError, match="unknown raft_small weights 'C_T_SKHT_K_V2'"):
        RaftFlow(model="raft_small", weights_name="C_T_SKHT_K_V2")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_raft_on_cuda_in_fp32_and_fp16_gives_the_cpus_flows(raft, raft_weights):
    # Tolerances for a GPU (not yet run on one): TF32 convolutions in fp32, float16 under autocast.
    frames = [texture(128, 136, seed) for seed in range(3)]
    on_cpu = raft.pairs(frames[:2], frames[1:])
    for precision, atol in (("fp32", 0.05), ("fp16", 0.2)):
        cuda = RaftFlow(raft_weights, model="raft_small", iters=2, device="cuda", precision=precision)
        batched = cuda.pairs(frames[:2], frames[1:])
        for (fwd, bwd), (cpu_fwd, cpu_bwd), pair in zip(batched, on_cpu, zip(frames[:2], frames[1:])):
            assert fwd.dtype == np.float32 and fwd.shape == (128, 136, 2)
            np.testing.assert_allclose(fwd, cpu_fwd, atol=atol)
            np.testing.assert_allclose(bwd, cpu_bwd, atol=atol)
            np.testing.assert_allclose(cuda.pair(*pair)[0], fwd, atol=atol / 2)
