"""The viewer's edits: in headless Chromium, merge a track into another, export EDITS.json, run
`vis-annotate fix` on it and check the MOTS file and the id maps; undo; the --serve save and its
checks over HTTP."""

from __future__ import annotations

import json
import shutil
import threading
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pycocotools import mask as mask_utils
from synth_runs import synth_config
from test_fix import tracks
from test_viewer import browser, css, frame_loaded, wait_for  # noqa: F401 - browser is a fixture

from vis_annotate.cli import main
from vis_annotate.run.runner import run
from vis_annotate.synth import generate
from vis_annotate.viewer import HOST, make_server, write_viewer

SEQ = "seq0000"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    synth = tmp_path_factory.mktemp("synth")
    generate(synth, preset="noisy", sequences=2, frames=12, height=96, width=320, seed=5)
    out = tmp_path_factory.mktemp("edits") / "out"
    # The edits below pick frames by where tracks end: their last views, no extension past them.
    assert run(synth_config(synth, out, extend_frames=0), progress=False).merged
    write_viewer(out)
    return out


@pytest.fixture
def out(dataset, tmp_path) -> Path:
    copy = tmp_path / "out"
    shutil.copytree(dataset, copy)
    return copy


def mots_tracks(path: Path) -> dict[int, dict[int, np.ndarray]]:
    """Track id -> frame -> mask, from a MOTS file (pycocotools decodes the RLE)."""
    out: dict[int, dict[int, np.ndarray]] = {}
    for line in path.read_text().splitlines():
        t, oid, _, h, w, counts = line.split()
        rle = {"size": [int(h), int(w)], "counts": counts.encode()}
        out.setdefault(int(oid) % 1000, {})[int(t)] = mask_utils.decode(rle).astype(bool)
    return out


def open_sequence(driver, url: str) -> None:
    driver.get(url)
    driver.refresh()
    wait_for(driver, lambda d: css(d, "#track-rows .track-row"), "the track rows")
    wait_for(driver, frame_loaded, "the frame")


def rows(driver) -> list[int]:
    return [int(r.get_attribute("data-track")) for r in css(driver, "#track-rows .track-row")]


def pick_target(driver, track: int) -> None:
    from selenium.webdriver.support.ui import Select

    Select(css(driver, "#edit-target")[0]).select_by_value(str(track))


def split_and_merge(driver, url: str) -> None:
    """Split track 1 at frame 8 (its frames 8.. become track 8), then merge track 8 into track 6
    (which ends at frame 7), with the buttons; undo a third edit from the pending list."""
    open_sequence(driver, f"{url}#seq={SEQ}&t=8&track=1")
    assert css(driver, "#track-rows .track-row.selected")[0].get_attribute("data-track") == "1"
    css(driver, "#btn-split")[0].click()
    wait_for(driver, lambda d: 8 in rows(d), "the split's new track in the timeline")
    # The split's new part is selected, ready to be merged.
    assert [r.get_attribute("data-track") for r in css(driver, "#track-rows .track-row.selected")] == ["8"]
    pick_target(driver, 6)
    css(driver, "#btn-merge")[0].click()
    wait_for(driver, lambda d: 8 not in rows(d), "the merged track to leave the timeline")
    assert rows(driver) == [1, 2, 3, 4, 5, 6, 7]
    assert "edited" in css(driver, '#track-rows .track-row[data-track="6"]')[0].get_attribute("class")
    # The masks of frame 8 on: what was track 1 is drawn as track 6.
    assert "6" in {p.get_attribute("data-track") for p in css(driver, "#masks path.mask")}

    # A merge of overlapping tracks is refused in the page, as fix would refuse it.
    css(driver, '#track-rows .track-row[data-track="2"] .track-label')[0].click()
    pick_target(driver, 1)
    css(driver, "#btn-merge")[0].click()
    assert "overlap in time" in css(driver, "#edit-error")[0].text
    # A third edit, undone with its button in the pending list.
    css(driver, "#btn-delete-track")[0].click()
    wait_for(driver, lambda d: len(css(d, "#pending-list .pending-item")) == 3, "the third edit")
    css(driver, "#pending-list .pending-item .undo-one")[2].click()
    wait_for(driver, lambda d: len(css(d, "#pending-list .pending-item")) == 2, "the undo")
    assert 2 in rows(driver)
    assert [li.get_attribute("data-op") for li in css(driver, "#pending-list .pending-item")] == ["split", "merge"]


def check_fixed(out: Path, before: dict[int, dict[int, np.ndarray]]) -> None:
    """The merge as the edits say: old track 1's frames 8.. and old track 6 are one track; old 1's
    frames 0..7 another; the rest as they were; in the id maps (cv2) and the MOTS file (pycocotools)."""
    expected = [m for tid, m in before.items() if tid not in (1, 6)]
    expected.append(before[6] | {t: m for t, m in before[1].items() if t >= 8})
    expected.append({t: m for t, m in before[1].items() if t < 8})
    for got in (tracks(out), mots_tracks(out / "mots" / f"{SEQ}.txt")):
        assert len(got) == len(expected)
        for want in expected:
            same = [
                tid
                for tid, m in got.items()
                if set(m) == set(want) and all(np.array_equal(m[t], want[t]) for t in want)
            ]
            assert len(same) == 1, sorted(want)


def test_merge_in_the_viewer_export_and_fix(browser, out, tmp_path):  # noqa: F811
    before = tracks(out)
    assert max(before[6]) == 7 and max(before[1]) == 11
    downloads = tmp_path / "downloads"
    downloads.mkdir()
    browser.execute_cdp_cmd("Page.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
    url = (out / "viewer" / "index.html").resolve().as_uri()
    split_and_merge(browser, url)
    css(browser, "#btn-export")[0].click()
    path = downloads / "EDITS.json"
    wait_for(browser, lambda d: path.is_file() and path.stat().st_size > 0, "the download")
    doc = json.loads(path.read_text())
    assert doc["format"] == "vis-annotate-edits" and doc["version"] == 1 and list(doc["base"]) == [SEQ]
    assert [(e["op"], e["track"]) for e in doc["edits"]] == [("split", 1), ("merge", 8)]
    assert doc["edits"][1]["into"] == 6 and "from" not in doc["edits"][1]
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert errors == []
    browser.get("about:blank")  # the page asks before leaving pending edits; leave it now

    result = CliRunner().invoke(main, ["fix", str(out), "--edits", str(path)])
    assert result.exit_code == 0, result.output
    check_fixed(out, before)
    # The viewer was written again: its tracks are the fixed ones.
    data = (out / "viewer" / "seq" / SEQ / "data.js").read_text()
    seq = json.loads(data[len("VisViewer.sequence(") : -3])
    assert [t["id"] for t in seq["tracks"]] == sorted(tracks(out))


@pytest.fixture
def served(out):
    server = make_server(out / "viewer", 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://{HOST}:{server.server_port}/"
    server.shutdown()
    server.server_close()
    thread.join(timeout=5)


def test_save_from_the_served_viewer(browser, out, served):  # noqa: F811
    before = tracks(out)
    split_and_merge(browser, served)
    assert css(browser, "#btn-save")[0].is_displayed()
    css(browser, "#btn-save")[0].click()
    wait_for(browser, lambda d: css(d, "#edit-status")[0].get_attribute("data-saved"), "the save")
    saved = Path(css(browser, "#edit-status")[0].get_attribute("data-saved"))
    document = browser.execute_script("return VisViewer.editsDocument()")
    browser.get("about:blank")
    assert saved.parent == out / "edits" and json.loads(saved.read_text()) == document
    assert CliRunner().invoke(main, ["fix", str(out), "--edits", str(saved)]).exit_code == 0
    check_fixed(out, before)


def post(url: str, body: bytes, content_type: str = "application/json", host: str | None = None) -> tuple[int, dict]:
    request = urllib.request.Request(url + "api/edits", data=body, method="POST")
    request.add_header("Content-Type", content_type)
    if host:
        request.add_header("Host", host)
    try:
        with urllib.request.urlopen(request, timeout=5) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_the_save_endpoint_checks_the_body_and_chooses_the_name(out, served):
    good = {"format": "vis-annotate-edits", "version": 1}
    good["edits"] = [{"op": "delete_track", "sequence": SEQ, "track": 3}]
    status, answer = post(served, json.dumps(good).encode())
    assert status == 201 and answer["saved"].startswith("edits/") and answer["saved"].endswith(".json")
    status, again = post(served, json.dumps(good).encode())  # the same second: another name
    assert status == 201 and again["saved"] != answer["saved"]
    assert sorted(p.name for p in (out / "edits").iterdir()) == sorted(
        a["saved"].split("/")[1] for a in (answer, again)
    )
    for body, kwargs, code, match in [
        (b"{", {}, 400, "not valid JSON"),
        (json.dumps({**good, "version": 7}).encode(), {}, 400, "version 7"),
        (json.dumps({**good, "edits": [{"op": "delete_track", "sequence": "x", "track": 1}]}).encode(), {}, 400, "x"),
        (json.dumps(good).encode(), {"content_type": "text/plain"}, 400, "application/json"),
        (json.dumps(good).encode(), {"host": "evil.example:80"}, 403, "127.0.0.1"),
    ]:
        status, answer = post(served, body, **kwargs)
        assert status == code and match in answer["error"], (status, answer)
    request = urllib.request.Request(served + "../../etc/x", data=b"{}", method="POST")
    request.add_header("Content-Type", "application/json")
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(request, timeout=5)
    assert err.value.code == 404
    assert len(list((out / "edits").iterdir())) == 2


def test_review_panel_wraps_and_the_frame_zooms(browser, out):  # noqa: F811
    # A long message without spaces must wrap inside the panel, not widen it.
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["sequences"][SEQ]["review"][0]["message"] = "x" * 400
    (out / "manifest.json").write_text(json.dumps(manifest))
    write_viewer(out)
    open_sequence(browser, (out / "viewer" / "index.html").resolve().as_uri() + f"#seq={SEQ}")
    panel = "const c = document.querySelector('.review-col'); return [c.scrollWidth, c.clientWidth]"
    scroll, client = browser.execute_script(panel)
    assert scroll <= client
    transform = "return document.getElementById('zoom').style.transform"
    css(browser, "#btn-zoom-in")[0].click()
    assert "scale(1.5)" in browser.execute_script(transform) and css(browser, "#zoom-level")[0].text == "150%"
    css(browser, "#main")[0].click()
    browser.switch_to.active_element.send_keys("0")
    assert "scale(1)" in browser.execute_script(transform)


def test_an_undo_takes_the_edits_that_needed_it_and_a_swap_fix_would_refuse_is_refused(browser, out):  # noqa: F811
    url = (out / "viewer" / "index.html").resolve().as_uri()
    split_and_merge(browser, url)  # split 1 at frame 8 (new track 8), merge 8 into 6
    css(browser, "#pending-list .pending-item .undo-one")[0].click()  # the split: the merge needed its track
    wait_for(browser, lambda d: not css(d, "#pending-list .pending-item"), "both edits to go")
    assert css(browser, "#edit-error")[0].text == "undone with it, as it needed that edit: merge 8 into 6"

    last = {tid: max(frames) for tid, frames in tracks(out).items()}
    a, b = sorted(last, key=last.get)[:2]  # the two tracks that end first
    t = max(last[a], last[b]) + 1
    open_sequence(browser, f"{url}#seq={SEQ}&t={t}&track={a}")
    pick_target(browser, b)
    css(browser, "#btn-swap")[0].click()
    assert f"neither track {a} nor track {b} has a frame from {t} on" in css(browser, "#edit-error")[0].text
    assert not css(browser, "#pending-list .pending-item")
    browser.get("about:blank")
