"""The inspection page on a generated dataset of a few thousand frames (``bench_scale.make_scale_dataset``):
the frame list is paged (each frame exactly once across pages, with and without the object filter), sort
by error puts the frames scored so far first while the rest are unscored, and the page fetches further
pages as its list is scrolled."""

from __future__ import annotations

import httpx
import pytest
from browser import artifact_path
from web_support import TIMEOUT_MS, wait_idle, watched_page

from kppaf_core.cli.bench_scale import make_scale_dataset
from kppaf_core.data.bop import BopDataset, PoseResult, write_results_csv
from kppaf_web.api import create_app
from kppaf_web.server import ServerThread

FRAMES = 1_050  # two scenes of 400 frames and one of 250


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return make_scale_dataset(tmp_path_factory.mktemp("scale") / "ycbv_like", FRAMES, frames_per_scene=400,
                              masks=False)


@pytest.fixture(scope="module")
def reference(root):
    """Every frame of the split, built by the plain reader: ids in order, obj_ids per id."""
    frames = list(BopDataset(root).frames("test"))
    ids = [f"test-{f.scene_id:06d}-{f.im_id:06d}" for f in frames]
    return ids, {i: sorted({inst.obj_id for inst in f.instances}) for i, f in zip(ids, frames)}, frames


@pytest.fixture(scope="module")
def server(root):
    with ServerThread(create_app(root)) as srv:
        yield srv


def all_pages(client, limit: int, **params) -> tuple[list[dict], int]:
    got, offset = [], 0
    while True:
        page = client.get("/api/frames", params={**params, "offset": offset, "limit": limit}).json()
        assert page["offset"] == offset and len(page["frames"]) <= limit
        got += page["frames"]
        if not page["frames"]:
            return got, page["total"]
        offset += limit


@pytest.mark.parametrize("limit", [1, 97, 400, 5000])
def test_pages_give_every_frame_exactly_once_in_id_order(server, reference, limit):
    ids, objs, _ = reference
    with httpx.Client(base_url=server.url, timeout=60) as c:
        if limit == 1:  # a page per frame: the first and last few suffice
            first = [c.get("/api/frames", params={"offset": k, "limit": 1}).json()["frames"][0]["id"]
                     for k in (0, 1, FRAMES - 1)]
            assert first == [ids[0], ids[1], ids[-1]]
            assert c.get("/api/frames", params={"offset": FRAMES, "limit": 1}).json()["frames"] == []
            return
        frames, total = all_pages(c, limit)
    assert total == FRAMES and [f["id"] for f in frames] == ids
    assert all(f["obj_ids"] == objs[f["id"]] and f["num_gt"] == 5 and not f["scored"] for f in frames)


def test_filtered_and_error_sorted_pages_give_each_frame_once(server, reference):
    ids, objs, _ = reference
    with httpx.Client(base_url=server.url, timeout=60) as c:
        info = c.get("/api/info").json()
        assert info["num_frames"] == FRAMES
        assert [o["obj_id"] for o in info["objects"]] == sorted({o for v in objs.values() for o in v})
        for obj in [o["obj_id"] for o in info["objects"]][:3]:
            want = [i for i in ids if obj in objs[i]]
            for sort in ("id", "error"):  # ground truth only: nothing is scored, so both are id order
                frames, total = all_pages(c, 150, obj_id=obj, sort=sort)
                assert total == len(want) and [f["id"] for f in frames] == want, (obj, sort)


def test_sort_by_error_puts_the_frames_scored_so_far_first(tmp_path, root, reference):
    """A results session whose board has scored only the frames asked for: those come first, failures
    first (more failing instances, then the worst error), then every unscored frame in id order."""
    ids, _, frames = reference
    shifted = {ids[900]: 400.0, ids[3]: 0.0, ids[500]: 15.0, ids[1049]: 400.0}  # mm added to x, per frame
    rows = []
    for fid, dt in shifted.items():
        f = frames[ids.index(fid)]
        for inst in f.instances:  # every instance estimated: none is missed
            rows.append(PoseResult(f.scene_id, f.im_id, inst.obj_id, 1.0, inst.R_cam_obj,
                                   inst.t_cam_obj_mm + [dt, 0.0, 0.0]))
    csv = tmp_path / "poses_ycbv-test.csv"
    write_results_csv(csv, rows)
    app = create_app(root, results=csv, precompute=False)  # no background thread: the board fills on request
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url, timeout=60) as c:
        for fid in shifted:
            assert c.get(f"/api/frames/{fid}/overlay").status_code == 200
        by_error, total = all_pages(c, 200, sort="error")
        listing = c.get("/api/frames", params={"sort": "error", "limit": 10}).json()
    assert total == FRAMES and listing["scored"] == 4
    got = [f["id"] for f in by_error]
    assert sorted(got) == sorted(ids)  # each frame once
    scored = by_error[:4]
    assert {f["id"] for f in scored} == set(shifted) and not any(f["scored"] for f in by_error[4:])
    keys = [(-(float("inf") if f["missed"] else f["error"] if f["error"] is not None else -1.0), -f["failed"])
            for f in scored]  # the worst error first (a miss the worst of all), then more failures
    assert keys == sorted(keys)
    assert {f["id"] for f in scored[:2]} == {ids[900], ids[1049]} and all(f["failed"] == 5 for f in scored[:2])
    assert scored[-1]["id"] == ids[3] and scored[-1]["failed"] == 0 and scored[-1]["error"] == pytest.approx(0, abs=1e-6)
    assert got[4:] == [i for i in ids if i not in shifted]  # the unscored frames after, in id order


def test_the_page_fetches_more_frames_when_its_list_is_scrolled(chromium, server, reference):
    ids, objs, _ = reference
    with watched_page(chromium) as page:
        page.goto(server.url)
        wait_idle(page)
        items = page.locator("#frame-list li")
        assert items.count() == 200  # one page, not the whole list
        assert f"{FRAMES} frames (the first 200 listed)" in page.inner_text("#frame-count")
        for listed in (400, 600):
            page.evaluate("() => { const l = document.getElementById('frame-list'); l.scrollTop = l.scrollHeight; }")
            page.wait_for_function(f"() => document.querySelectorAll('#frame-list li').length === {listed}",
                                   timeout=TIMEOUT_MS)
            wait_idle(page)
        assert [items.nth(k).get_attribute("data-id") for k in (0, 399, 599)] == [ids[0], ids[399], ids[599]]
        # The list stays scrolled down where the pages were appended (not back at the selected first frame).
        assert page.evaluate("() => document.getElementById('frame-list').scrollTop") > 200 * 40
        page.locator("#browser").screenshot(path=str(artifact_path("inspect_scale_scrolled.png")))

        # The "more" button does the same; the key past the last listed frame fetches the next page too.
        page.click("#more-frames")
        page.wait_for_function("() => document.querySelectorAll('#frame-list li').length === 800", timeout=TIMEOUT_MS)
        wait_idle(page)
        page.locator("#frame-list li").nth(799).click()
        wait_idle(page)
        page.locator("body").press("j")
        page.wait_for_function(f"() => window.kppaf.state.overlay.frame.id === {ids[800]!r}", timeout=TIMEOUT_MS)
        assert items.count() == 1000

        # The object filter starts again at its first page, and its pages scroll in the same way.
        obj = sorted({o for v in objs.values() for o in v})[0]
        want = [i for i in ids if obj in objs[i]]
        page.select_option("#obj-filter", str(obj))
        page.wait_for_function(f"() => document.getElementById('frame-count').textContent.startsWith('{len(want)} frames')",
                               timeout=TIMEOUT_MS)
        wait_idle(page)
        assert items.count() == min(200, len(want))
        if len(want) > 200:
            page.evaluate("() => { const l = document.getElementById('frame-list'); l.scrollTop = l.scrollHeight; }")
            page.wait_for_function(f"() => document.querySelectorAll('#frame-list li').length === {min(400, len(want))}",
                                   timeout=TIMEOUT_MS)
        listed = [items.nth(k).get_attribute("data-id") for k in range(items.count())]
        assert listed == want[: len(listed)]
        page.select_option("#sort", "error")
        page.wait_for_function(f"() => document.querySelector('#frame-list li').dataset.id === {want[0]!r}",
                               timeout=TIMEOUT_MS)
        wait_idle(page)
        assert items.count() == min(200, len(want))
        assert not page.problems, page.problems
