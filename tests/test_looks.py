"""How renders and depth pictures read: panel titles, the flow colour key, labels that do not
overlap, an MP4 codec browsers play where OpenCV has one, depth with its colour bar."""

from __future__ import annotations

import cv2
import numpy as np

from insta_dm.visualize import colorize_disparity, disparity_scale, with_depth_bar
from vis_annotate.render import MP4_CODECS, draw_instances, draw_title, flow_key, flow_to_color, render_sequence
from vis_annotate.render import _draw_label as draw_label
from vis_annotate.writers.instadm import write_flow, write_image


def test_labels_at_the_same_corner_do_not_overlap():
    image = np.zeros((120, 200, 3), np.uint8)
    taken: list = []
    for _ in range(3):
        draw_label(image, "12 car", 50, 60, (255, 0, 0), taken)
    for i, (a0, b0, a1, b1) in enumerate(taken):
        for c0, d0, c1, d1 in taken[i + 1 :]:
            assert a1 <= c0 or c1 <= a0 or b1 <= d0 or d1 <= b0, taken


def test_draw_instances_moves_the_tag_of_a_neighbour():
    rgb = np.full((120, 200, 3), 90, np.uint8)
    ids = np.zeros((120, 200), np.uint16)
    ids[60:80, 40:60] = 1001
    ids[61:80, 62:70] = 1002  # its tag would start 2 px right of and 1 px below the first one's
    out = draw_instances(rgb, ids)
    only_first = draw_instances(rgb, np.where(ids == 1001, ids, 0).astype(np.uint16))
    # The second tag is drawn away from the first: the first tag's area is as when drawn alone.
    rows = np.nonzero((only_first != draw_instances(rgb, np.where(ids == 1001, ids, 0), labels=False)).any(2))[0]
    top, bottom = rows.min(), rows.max()
    np.testing.assert_array_equal(out[top : bottom + 1, 40:60], only_first[top : bottom + 1, 40:60])


def test_flow_key_is_the_wheel_of_the_panel():
    key = flow_key(10, 5.0)
    np.testing.assert_array_equal(key[10, 10], (255, 255, 255))  # zero flow: white
    np.testing.assert_array_equal(key[10, 20], flow_to_color(np.float32([[[5.0, 0.0]]]), 5.0)[0, 0])  # rightward
    np.testing.assert_array_equal(key[20, 10], flow_to_color(np.float32([[[0.0, 5.0]]]), 5.0)[0, 0])  # downward
    assert (key[0, 0] == 40).all()  # outside the disc


def test_titles_darken_a_band_of_large_panels_only():
    panel = np.full((128, 256, 3), 200, np.uint8)
    titled = draw_title(panel.copy(), "forward flow")
    assert titled[2, 2].max() < 100 and (titled[-1] == 200).all()
    small = np.full((40, 41, 3), 200, np.uint8)
    assert (draw_title(small.copy(), "x") == 200).all()


def _dataset(root, h=128, w=256, frames=3):
    for t in range(frames):
        write_image(root / "image" / "s" / f"{t:04d}.jpg", np.full((h, w, 3), 120, np.uint8))
        ids = np.zeros((h, w), np.uint16)
        ids[60:90, 20 + 3 * t : 60 + 3 * t] = 1001
        (root / "instances" / "s").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "instances" / "s" / f"{t:04d}.png"), ids)
        if t < frames - 1:
            write_flow(root / "flow_f" / "s" / f"{t:04d}.flo", np.tile(np.float32([3, 0]), (h, w, 1)))
            write_flow(root / "flow_b" / "s" / f"{t:04d}.flo", np.tile(np.float32([-3, 0]), (h, w, 1)))
    return root


def test_render_titles_panels_and_keys_the_flow(tmp_path):
    root = _dataset(tmp_path)
    folder = render_sequence(root, "s", flow=True)
    picture = cv2.imread(str(folder / "0000.jpg"))[..., ::-1]
    overlay, flow = picture[:128], picture[128:]
    assert overlay[3, 3].max() < 90  # the title band over the grey frame
    np.testing.assert_allclose(flow[100:120, 20:200].mean(axis=(0, 1)), (255, 0, 0), atol=10)  # flow: red
    r = 16  # min(128, 256) // 8: the key's radius, its centre white
    np.testing.assert_allclose(flow[3 + r, 256 - 2 * r - 4 + r], (255, 255, 255), atol=30)


def _can_encode(fourcc: str, path) -> bool:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10, (64, 48))
    ok = writer.isOpened()
    writer.release()
    path.unlink(missing_ok=True)
    return ok


def test_mp4_takes_the_first_codec_browsers_play(tmp_path, caplog):
    expected = next(codec for fourcc, codec in MP4_CODECS if _can_encode(fourcc, tmp_path / "probe.mp4"))
    path = render_sequence(_dataset(tmp_path / "d", 48, 64), "s", mp4=True)
    fourcc = int(cv2.VideoCapture(str(path)).get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode().lower()
    names = {"H.264": ("avc1", "h264"), "VP9": ("vp90", "vp09"), "MPEG-4 part 2": ("mp4v", "fmp4")}
    assert fourcc in names[expected]
    assert ("browsers do not play" in caplog.text) == (expected == "MPEG-4 part 2")


def test_depth_bar_runs_from_near_bright_to_far_dark():
    depth = np.linspace(2.0, 50.0, 96 * 192, dtype=np.float32).reshape(96, 192)
    rgb = colorize_disparity(depth)
    out = with_depth_bar(rgb, depth)
    assert out.shape == rgb.shape
    levels = np.linspace(255, 0, 96).astype(np.uint8)  # row -> level of the bar
    magma = cv2.cvtColor(cv2.applyColorMap(levels[None, [2, 95]], cv2.COLORMAP_MAGMA), cv2.COLOR_BGR2RGB)[0]
    np.testing.assert_array_equal(out[2, -1], magma[0])  # near the top: about the brightest colour
    np.testing.assert_array_equal(out[95, -1], magma[1])  # bottom: the darkest (level 0)
    assert levels[95] == 0 and levels[2] > 240
    np.testing.assert_array_equal(out[:, :100], rgb[:, :100])  # the picture itself untouched
    assert disparity_scale(depth) > 0
