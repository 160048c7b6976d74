"""The browser viewer: its data against the dataset, reuse, the local server, and the app in Chromium."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from vis_annotate.cli import main
from vis_annotate.config import resolve_config
from vis_annotate.instances import frame_runs
from vis_annotate.run.runner import run
from vis_annotate.synth import generate
from vis_annotate.viewer import HOST, make_server, write_viewer
from vis_annotate.viewer.data import mask_polygons, read_tracks_file, review_entries

FRAMES, H, W = 8, 96, 320
WITH_TRACKS_FILE = "seq0000"  # the fixture writes its own tracks.json and review list for this one,
OWN_REVIEW = "seq0002"  # leaves this one's as the run wrote them, and removes seq0001's tracks.json
KNOWN_TRACKS = {WITH_TRACKS_FILE, OWN_REVIEW}
FAILED = {"seq0099": "ValueError: /data/seq0099/000004.png: cannot read the frame"}


def tracks_in_id_maps(root: Path, name: str) -> dict[int, list[int]]:
    """Track id -> sorted frames where instances/<seq>/*.png holds it."""
    out: dict[int, list[int]] = {}
    for t, path in enumerate(sorted((root / "instances" / name).glob("*.png"))):
        ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        for value in np.unique(ids[ids > 0]):
            out.setdefault(int(value) % 1000, []).append(t)
    return out


def by_doubt(review: list[dict]) -> list[dict]:
    """Worst doubt first, as the viewer lists them (equal doubts in the list's order)."""
    return sorted(review, key=lambda e: -e["doubt"])


def add_review_fixture(root: Path) -> dict[str, list[dict]]:
    """Review entries in manifest.json (made from the real tracks) in place of the run's own but in
    one sequence, a tracks.json for another with one interpolated frame per long track, and a
    failed sequence."""
    manifest = json.loads((root / "manifest.json").read_text())
    reviews = {}
    for name in manifest["sequences"]:
        if name == OWN_REVIEW:
            reviews[name] = manifest["sequences"][name]["review"]
            assert reviews[name], "the noisy preset leaves something to review"
            continue
        tracks = tracks_in_id_maps(root, name)
        ids = sorted(tracks)
        review = [
            {"kind": "near_tau", "track": ids[-1], "frame": tracks[ids[-1]][0], "doubt": 0.55,
             "message": "matched at IoU 0.52, tau 0.5", "detail": {"iou": 0.52, "tau": 0.5}},
            {"kind": "close_margin", "track": ids[0], "frame": tracks[ids[0]][-1], "doubt": 0.9,
             "message": "runner-up within 0.03 IoU", "detail": {"iou": 0.61, "runner_up": 0.58}},
            {"kind": "short_track", "track": 999, "frame": 0, "doubt": 0.2,
             "message": "a track dropped by min-hits", "detail": {}},
        ]  # fmt: skip
        manifest["sequences"][name]["review"] = review
        reviews[name] = review
        if name == WITH_TRACKS_FILE:
            entries = []
            for tid, frames in tracks.items():
                interpolated = frames[1:2] if len(frames) >= 3 else []
                entries.append(
                    {"id": tid, "category": 1, "coco_category": 3, "interpolated": interpolated,
                     "frames": [t for t in frames if t not in interpolated]}
                )  # fmt: skip
            (root / ".state" / name / "tracks.json").write_text(json.dumps({"tracks": entries}))
        else:  # as a dataset written before runs kept tracks.json
            (root / ".state" / name / "tracks.json").unlink()
    manifest["failed"] = FAILED
    (root / "manifest.json").write_text(json.dumps(manifest))
    return reviews


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> tuple[Path, dict[str, list[dict]]]:
    synth = tmp_path_factory.mktemp("synth")
    generate(synth, preset="noisy", sequences=3, frames=FRAMES, height=H, width=W, seed=5)
    out = tmp_path_factory.mktemp("dataset")
    cfg = resolve_config("folder", synth / "input", out, detections=str(synth / "detections.json"))
    summary = run(cfg, progress=False)
    assert summary.merged and not summary.failed
    return out, add_review_fixture(out)


@pytest.fixture(scope="module")
def viewer(dataset) -> Path:
    root, _ = dataset
    index = write_viewer(root)
    assert index == root / "viewer" / "index.html"
    return index.parent


def read_js(path: Path, function: str) -> dict:
    text = path.read_text()
    prefix = f"VisViewer.{function}("
    assert text.startswith(prefix) and text.endswith(");\n"), path
    return json.loads(text[len(prefix) : -3])


def expand(runs_: list[list[int]] | None) -> list[int]:
    return [t for a, b in runs_ or [] for t in range(a, b + 1)]


# ---------- the data ----------


def test_runs():
    assert frame_runs([5, 0, 1, 2, 2]) == [[0, 2], [5, 5]]
    assert frame_runs([]) == []


def test_mask_polygons_trace_pixel_centres_with_holes():
    mask = np.zeros((12, 12), bool)
    mask[2:10, 3:11] = True
    mask[5:7, 6:8] = False
    outer, hole = sorted(mask_polygons(mask), key=len, reverse=True)[:2]
    corners = lambda p: sorted(zip(p[::2], p[1::2]))  # noqa: E731
    assert corners(outer) == [(3, 2), (3, 9), (10, 2), (10, 9)]
    xs, ys = hole[::2], hole[1::2]  # the ring of mask pixels around the hole
    assert (min(xs), max(xs), min(ys), max(ys)) == (5, 8, 4, 7)


def test_data_lists_every_track_with_its_frames(dataset, viewer):
    root, reviews = dataset
    index = read_js(viewer / "data" / "index.js", "dataset")
    names = sorted(json.loads((root / "manifest.json").read_text())["sequences"])
    assert [s["name"] for s in index["sequences"]] == names
    assert index["failed"] == [{"name": n, "error": e} for n, e in FAILED.items()]
    assert index["totals"]["frames"] == len(names) * FRAMES
    for entry in index["sequences"]:
        name = entry["name"]
        data = read_js(viewer / "seq" / entry["dir"] / "data.js", "sequence")
        expected = tracks_in_id_maps(root, name)
        assert [t["id"] for t in data["tracks"]] == sorted(expected) and entry["tracks"] == len(expected)
        assert data["interpolation_known"] == (name in KNOWN_TRACKS)
        own = {t["id"]: t for t in json.loads((root / ".state" / OWN_REVIEW / "tracks.json").read_text())["tracks"]}
        for track in data["tracks"]:
            seen = expected[track["id"]]
            assert sorted(expand(track["matched"]) + expand(track["interpolated"])) == seen
            if name == WITH_TRACKS_FILE:
                assert expand(track["interpolated"]) == (seen[1:2] if len(seen) >= 3 else [])
            elif name == OWN_REVIEW:
                assert expand(track["interpolated"]) == own[track["id"]]["interpolated"]
            else:
                assert track["interpolated"] is None
            flagged = sorted({e["frame"] for e in reviews[name] if e["track"] == track["id"]})
            assert track["flagged"] == flagged
        assert data["review"] == by_doubt(reviews[name])
        assert len(data["stems"]) == FRAMES == len(list((viewer / "seq" / entry["dir"] / "frame").glob("*.jpg")))
        assert len(list((viewer / "seq" / entry["dir"] / "occlusion").glob("*.png"))) == FRAMES - 1


def test_polygons_redraw_the_id_maps(dataset, viewer):
    root, _ = dataset
    name = "seq0001"
    data = read_js(viewer / "seq" / name / "data.js", "sequence")
    stems = data["stems"]
    for t, instances in enumerate(data["frames"]):
        ids = cv2.imread(str(root / "instances" / name / f"{stems[t]}.png"), cv2.IMREAD_UNCHANGED)
        assert sorted(tid for tid, _ in instances) == sorted({int(v) % 1000 for v in np.unique(ids[ids > 0])})
        for tid, polygons in instances:
            drawn = np.zeros(ids.shape, np.uint8)
            for p in polygons:  # even-odd: each polygon flips the pixels it covers
                one = np.zeros_like(drawn)
                cv2.fillPoly(one, [np.reshape(p, (-1, 2)).astype(np.int32)], 1)
                drawn ^= one
            truth = ids % 1000 == tid
            iou = (truth & (drawn > 0)).sum() / (truth | (drawn > 0)).sum()
            assert iou > 0.85, (t, tid, iou)


def test_frames_are_small_jpegs(viewer):
    frame = next((viewer / "seq" / "seq0000" / "frame").glob("*.jpg"))
    assert cv2.imread(str(frame)).shape == (H, W, 3)
    assert frame.stat().st_size < 40_000


def test_wide_frames_shrink_but_masks_keep_source_coordinates(dataset, tmp_path):
    root, _ = dataset
    copy = tmp_path / "copy"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("viewer"))
    write_viewer(copy, max_width=160)
    data = read_js(copy / "viewer" / "seq" / "seq0000" / "data.js", "sequence")
    assert data["size"] == [160, 48] and data["source_size"] == [W, H]
    frame = next((copy / "viewer" / "seq" / "seq0000" / "frame").glob("*.jpg"))
    assert cv2.imread(str(frame)).shape == (48, 160, 3)
    xs = [x for instances in data["frames"] for _, polys in instances for p in polys for x in p[::2]]
    assert max(xs) > 160  # polygons stay in source pixels (the SVG's viewBox is the source frame)
    # Written again without the option (as `fix` does after an edit): the width it was given stays.
    write_viewer(copy)
    assert read_js(copy / "viewer" / "seq" / "seq0000" / "data.js", "sequence")["size"] == [160, 48]
    write_viewer(copy, max_width=W)
    assert read_js(copy / "viewer" / "seq" / "seq0000" / "data.js", "sequence")["size"] == [W, H]


def test_unchanged_sequences_are_reused(dataset, tmp_path):
    root, _ = dataset
    copy = tmp_path / "copy"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("viewer"))
    write_viewer(copy)
    frame = lambda seq: next((copy / "viewer" / "seq" / seq / "frame").glob("*.jpg"))  # noqa: E731
    before = {seq: frame(seq).stat().st_mtime_ns for seq in ("seq0000", "seq0001")}
    # Change one id map of seq0001: only that sequence is written again.
    path = sorted((copy / "instances" / "seq0001").glob("*.png"))[0]
    ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    ids[ids > 0] = 0
    cv2.imwrite(str(path), ids)
    write_viewer(copy)
    assert frame("seq0000").stat().st_mtime_ns == before["seq0000"]
    assert frame("seq0001").stat().st_mtime_ns != before["seq0001"]
    data = read_js(copy / "viewer" / "seq" / "seq0001" / "data.js", "sequence")
    assert data["frames"][0] == []


def test_parallel_jobs_write_the_same_viewer(dataset, viewer, tmp_path):
    root, _ = dataset
    copy = tmp_path / "copy"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("viewer"))
    write_viewer(copy, jobs=2)
    for name in ("seq0000", "seq0001"):
        assert (copy / "viewer" / "seq" / name / "data.js").read_text() == (
            viewer / "seq" / name / "data.js"
        ).read_text()
    with pytest.raises(ValueError, match="jobs must be at least 1"):
        write_viewer(copy, jobs=0)


def test_before_the_merge_only_finished_sequences_are_shown(dataset, tmp_path):
    root, _ = dataset
    copy = tmp_path / "copy"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("viewer", "manifest.json"))
    (copy / ".state" / "seq0001" / "done.json").unlink()  # still being annotated
    index = read_js(write_viewer(copy).parent / "data" / "index.js", "dataset")
    assert [s["name"] for s in index["sequences"]] == ["seq0000", OWN_REVIEW]
    assert not index["has_manifest"] and index["sequences"][0]["review"] is None


def test_bad_review_entries_name_the_manifest_and_the_entry(tmp_path):
    path = tmp_path / "manifest.json"
    good = {"kind": "near_tau", "track": 1, "frame": 2, "doubt": 0.5, "message": "m", "detail": {"iou": 0.5}}
    assert review_entries(path, {"review": [good]}, "s", 5)[0]["detail"] == {"iou": 0.5}
    assert review_entries(path, {}, "s", 5) is None
    for bad, match in [
        (good | {"frame": 5}, r"frame 5 outside 0..4"),
        (good | {"doubt": 1.5}, r"doubt 1.5 outside"),
        (good | {"track": "1"}, r"field 'track' must be int"),
        (good | {"frame": 1.5}, r"field 'frame' must be int"),
        ({k: v for k, v in good.items() if k != "message"}, r"field 'message' must be str"),
    ]:
        with pytest.raises(ValueError, match=rf"manifest\.json: sequences\.s\.review\[0\]: {match}"):
            review_entries(path, {"review": [good, bad][::-1]}, "s", 5)


def test_bad_tracks_file_is_named(tmp_path):
    path = tmp_path / "tracks.json"
    assert read_tracks_file(path, 4) is None
    path.write_text('{"tracks": [{"id": 1, "frames": [0, 7], "interpolated": []}]}')
    with pytest.raises(ValueError, match=r"tracks\.json: track 1 lists frame 7"):
        read_tracks_file(path, 4)
    path.write_text('{"tracks": [{"frames": []}]}')
    with pytest.raises(ValueError, match=r"tracks\.json: expected"):
        read_tracks_file(path, 4)
    path.write_text("{")
    with pytest.raises(ValueError, match=r"tracks\.json: not valid JSON"):
        read_tracks_file(path, 4)


def test_not_a_dataset(tmp_path):
    with pytest.raises(FileNotFoundError, match="no image/ folder"):
        write_viewer(tmp_path)
    result = CliRunner().invoke(main, ["view", str(tmp_path)])
    assert result.exit_code == 2 and "no image/ folder" in result.output


def test_cli_view_writes_and_names_the_page(dataset, viewer):
    root, _ = dataset
    result = CliRunner().invoke(main, ["view", str(root)])
    assert result.exit_code == 0, result.output
    assert (root / "viewer" / "index.html").resolve().as_uri() in result.output


def test_cli_serves_on_loopback(dataset, viewer):
    root, _ = dataset
    command = [sys.executable, "-m", "vis_annotate.cli", "view", str(root), "--serve", "0"]
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        try:
            line = proc.stdout.readline()
            match = re.search(r"at (http://127\.0\.0\.1:\d+/)", line)
            assert match, line + proc.stderr.read()
            with urllib.request.urlopen(match.group(1) + "data/index.js", timeout=5) as response:
                assert response.read().startswith(b"VisViewer.dataset(")
        finally:
            proc.terminate()
            proc.wait(timeout=10)


@pytest.fixture
def http_server(viewer):
    server = make_server(viewer, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://{HOST}:{server.server_port}/"
    server.shutdown()
    server.server_close()
    thread.join(timeout=5)


def test_server_listens_on_loopback_only(viewer, http_server):
    assert http_server.startswith("http://127.0.0.1:")
    with urllib.request.urlopen(http_server, timeout=5) as response:
        assert response.status == 200 and b"vis-annotate viewer" in response.read()
    with urllib.request.urlopen(http_server + "seq/seq0000/data.js", timeout=5) as response:
        assert response.read().startswith(b"VisViewer.sequence(")
    with pytest.raises(FileNotFoundError, match="no index.html"):
        make_server(viewer.parent, 0)


# ---------- the app in headless Chromium ----------


@pytest.fixture(scope="module")
def browser():
    """Debian's headless Chromium through selenium; skipped (with the reason) when it cannot start."""
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (the test extra)")
    from selenium.common.exceptions import WebDriverException
    from selenium.webdriver.chrome.service import Service

    binary = next((shutil.which(n) for n in ("chromium", "chromium-browser") if shutil.which(n)), None)
    driver_path = shutil.which("chromedriver")
    if binary is None or driver_path is None:
        pytest.skip("no chromium + chromedriver on PATH (Debian: apt-get install chromium chromium-driver)")
    profile = tempfile.mkdtemp(prefix="vis-annotate-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={profile}",
        "--window-size=1440,1000",
    ):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    try:
        driver = webdriver.Chrome(service=Service(driver_path), options=options)
    except WebDriverException as e:
        shutil.rmtree(profile, ignore_errors=True)
        pytest.skip(f"chromium did not start: {e.msg}")
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()
    shutil.rmtree(profile, ignore_errors=True)


def wait_for(driver, condition, what: str, timeout: float = 10.0):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout).until(lambda d: condition(d), message=f"waiting for {what}")


def css(driver, selector):
    from selenium.webdriver.common.by import By

    return driver.find_elements(By.CSS_SELECTOR, selector)


def shown_frame(driver) -> int:
    return int(css(driver, "#frame-index")[0].get_attribute("data-frame"))


def frame_loaded(driver) -> bool:
    return driver.execute_script("const i = document.getElementById('frame'); return i.complete && i.naturalWidth > 0")


def check_in_browser(driver, url: str, root: Path, reviews: dict[str, list[dict]]) -> None:
    driver.get(url)
    wait_for(driver, lambda d: css(d, "#sequence-list .seq-item"), "the sequence list")
    names = sorted(reviews)
    assert [a.get_attribute("data-seq") for a in css(driver, "#sequence-list .seq-item")] == names
    assert [li.get_attribute("data-seq") for li in css(driver, "#failed-list .failed-item")] == list(FAILED)

    for name in names:
        css(driver, f'.seq-item[data-seq="{name}"]')[0].click()
        wait_for(driver, lambda d, name=name: css(d, "#seq-name")[0].text == name, f"sequence {name}")
        wait_for(driver, frame_loaded, "the first frame")
        expected = tracks_in_id_maps(root, name)
        rows = [int(r.get_attribute("data-track")) for r in css(driver, "#track-rows .track-row")]
        assert rows == sorted(expected)
        assert css(driver, "#interpolation-note")[0].is_displayed() == (name not in KNOWN_TRACKS)
        stems = sorted(p.stem for p in (root / "image" / name).glob("*.jpg"))
        assert shown_frame(driver) == 0
        assert css(driver, "#frame")[0].get_attribute("src").endswith(f"/frame/{stems[0]}.jpg")

        # Stepping shows the next frame: its number, its file and different pixels.
        before = css(driver, "#stage")[0].screenshot_as_png
        css(driver, "#btn-next")[0].click()
        wait_for(driver, lambda d: shown_frame(d) == 1, "frame 1")
        wait_for(driver, frame_loaded, "frame 1 to load")
        assert css(driver, "#frame")[0].get_attribute("src").endswith(f"/frame/{stems[1]}.jpg")
        assert css(driver, "#stage")[0].screenshot_as_png != before
        css(driver, "#main")[0].click()
        driver.switch_to.active_element.send_keys("\ue014")  # ArrowRight
        wait_for(driver, lambda d: shown_frame(d) == 2, "frame 2 by the arrow key")

        # The review list, worst first (the run's own in OWN_REVIEW); an entry jumps to its frame
        # and highlights its track.
        items = css(driver, "#review-list .review-item")
        expected_review = by_doubt(reviews[name])
        shown = [float(i.find_element("css selector", ".doubt b").text) for i in items]
        assert shown == pytest.approx([e["doubt"] for e in expected_review], abs=0.005 + 1e-9)
        assert [(int(i.get_attribute("data-track")), int(i.get_attribute("data-frame"))) for i in items] == [
            (e["track"], e["frame"]) for e in expected_review
        ]
        worst = expected_review[0]
        items[0].click()
        frame = worst["frame"]
        wait_for(driver, lambda d, frame=frame: shown_frame(d) == frame, f"the review entry's frame {frame}")
        assert [int(r.get_attribute("data-track")) for r in css(driver, "#track-rows .track-row.selected")] == [
            worst["track"]
        ]
        assert {p.get_attribute("data-track") for p in css(driver, "#masks path.selected")} == {str(worst["track"])}
        assert css(driver, "#masks.has-selection")

    # A link names the sequence, frame and track.
    driver.get(f"{url}#seq={names[-1]}&t=3")
    driver.refresh()
    wait_for(driver, lambda d: css(d, "#seq-name") and css(d, "#seq-name")[0].text == names[-1], "the linked sequence")
    wait_for(driver, lambda d: shown_frame(d) == 3, "the linked frame")

    errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    assert errors == []


def test_viewer_from_disk_in_chromium(browser, dataset, viewer, tmp_path, record_property):
    root, reviews = dataset
    check_in_browser(browser, (viewer / "index.html").resolve().as_uri(), root, reviews)
    # The picture a reviewer sees: the first sequence, flow and occlusion on, a review entry open.
    browser.get((viewer / "index.html").resolve().as_uri() + "#seq=seq0000")
    browser.refresh()
    wait_for(browser, lambda d: css(d, "#review-list .review-item"), "the review list")
    for toggle in ("#toggle-flow", "#toggle-occlusion"):
        css(browser, toggle)[0].click()
    css(browser, "#review-list .review-item")[1].click()
    wait_for(browser, frame_loaded, "the frame")
    shot = tmp_path / "viewer.png"
    browser.save_screenshot(str(shot))
    assert shot.stat().st_size > 10_000
    record_property("screenshot", str(shot))
    print(f"viewer screenshot: {shot}")


def test_viewer_over_http_in_chromium(browser, dataset, http_server):
    root, reviews = dataset
    check_in_browser(browser, http_server, root, reviews)


def test_the_header_shows_the_run_settings_the_tracker_ones_included(dataset, viewer):
    root, _ = dataset
    config = json.loads((root / "manifest.json").read_text())["config"]
    shown = read_js(viewer / "data" / "index.js", "dataset")["config"]
    for key in ("tau", "max_lost", "min_hits"):
        assert shown[key] == config["tracker"][key]
    assert shown["flow"] == config["flow"] and shown["segmenter"] == config["segmenter"]
