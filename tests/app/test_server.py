"""The authoring server in-process (a real viser server on port 0, no browser) and ``kppaf author``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.objects.mesh import MeshError, surface_distance

from kppaf_app.server import AuthorApp, start

REPO = Path(__file__).resolve().parents[2]
CAN = REPO / "keypoint_sets" / "meshes" / "can" / "can.obj"


@pytest.fixture
def app(tmp_path):
    app = start(CAN, keypoints=tmp_path / "can.json", port=0)
    yield app
    app.stop()


def eye(app: AuthorApp) -> np.ndarray:
    return np.asarray(app.server.initial_camera.position, dtype=np.float64)


def click_at(app: AuthorApp, target_obj: np.ndarray) -> str:
    """Click from the initial camera towards an object-frame point."""
    T = app.T_world_obj()
    target = T[:3, :3] @ target_obj + T[:3, 3]
    return app.handle_click(eye(app), target - eye(app))


def world_hit(app: AuthorApp, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """An independent reference: the mesh moved into the world, cast with trimesh's own intersector."""
    mesh = app.loaded.mesh
    T = app.T_world_obj()
    world = trimesh.Trimesh(mesh.vertices @ T[:3, :3].T + T[:3, 3], mesh.faces, process=False)
    loc, _, _ = trimesh.ray.ray_triangle.RayMeshIntersector(world).intersects_location(
        origin[None], direction[None], multiple_hits=False)
    return np.linalg.inv(T) @ np.append(loc[0], 1.0)


def test_start_serves_the_page_on_a_free_port(app):
    assert app.url == f"http://127.0.0.1:{app.port}/" and app.port > 0
    with urllib.request.urlopen(app.url, timeout=10) as r:
        assert r.status == 200
    # Centred: the bounding-box centre sits at the world origin.
    T = app.T_world_obj()
    np.testing.assert_allclose(T[:3, :3] @ app.mesh.centre_mm + T[:3, 3], 0.0, atol=1e-9)


def test_a_click_adds_a_keypoint_on_the_surface_and_draws_it(app):
    msg = app.handle_click(eye(app), -eye(app))  # through the centre of the view
    assert msg.startswith("added kp0")
    (kp,) = app.state.doc.keypoints
    assert surface_distance(app.loaded.mesh, np.array([kp.xyz]))[0] < 1e-6
    np.testing.assert_allclose(kp.xyz, world_hit(app, eye(app), -eye(app))[:3], atol=1e-6)
    sphere = app._drawn[kp.uid]["sphere"]
    np.testing.assert_allclose(sphere.position, kp.xyz)
    assert app.state.selected == kp.uid
    assert "kp0" in app.gui_table.content and f"{kp.xyz[0]:.2f}" in app.gui_table.content
    # Missing the object changes nothing.
    assert app.handle_click(eye(app), eye(app)) == "missed the object"
    assert len(app.state.doc.keypoints) == 1


@pytest.mark.parametrize("up", ["+x", "-y"])
def test_picking_accounts_for_the_scene_transform(app, up):
    app._set_up_axis(up)
    ray = -eye(app) + np.array([0.05, -0.05, 0.1]) * app.diameter
    app.handle_click(eye(app), ray)
    (kp,) = app.state.doc.keypoints
    np.testing.assert_allclose(kp.xyz, world_hit(app, eye(app), ray)[:3], atol=1e-6)


def test_clicking_a_keypoint_selects_it_and_the_modes_move_and_connect(app):
    top = app.mesh.centre_mm + [0, 0, 40.0]
    click_at(app, app.mesh.centre_mm)
    click_at(app, top)
    a, b = [k.uid for k in app.state.doc.keypoints]
    assert click_at(app, np.array(app.state.doc.keypoint(a).xyz)) == "selected kp0"
    assert len(app.state.doc.keypoints) == 2 and app.state.selected == a
    app.gui_mode.value = "move selected here"
    before = app.state.doc.keypoint(a).xyz
    assert click_at(app, app.mesh.centre_mm - [0, 0, 40.0]).startswith("moved kp0")
    assert app.state.doc.keypoint(a).xyz != before
    app.gui_mode.value = "pick edge ends"
    click_at(app, np.array(app.state.doc.keypoint(a).xyz))
    assert click_at(app, np.array(app.state.doc.keypoint(b).xyz)) == "edge kp0-kp1 added"
    assert app.state.doc.edges == ((a, b),) and app._drawn_edges is not None
    app.gui_mode.value = "select / drag"
    assert click_at(app, app.mesh.centre_mm + [0, 0, 10.0]) == "selection cleared"


def test_gui_actions_report_errors_instead_of_raising(app):
    event = SimpleNamespace(client=None, target=None)
    app._action(app._delete)(event)
    assert "select a keypoint first" in app.messages[-1]
    app._action(app._default_edges)(event)
    assert "at least 2 keypoints" in app.messages[-1]
    app.gui_fps_k.value = 8
    app._action(lambda: app._fps(replace=True))(event)
    assert len(app.state.doc.keypoints) == 8 and "8 FPS keypoints" in app.messages[-1]
    app._action(app._default_edges)(event)
    assert "12 edges" in app.messages[-1] and "no problems" in app.gui_problems.content
    app.state.select(app.state.doc.keypoints[2].uid)
    app.gui_name.value = "kp5"
    app._action(app._rename)(event)
    assert "already exists" in app.messages[-1]
    app._action(lambda: app._reorder(-1))(event)
    assert app.state.doc.names()[1] == "kp2"
    app.gui_sym_axis.value = "0 0"
    app._action(lambda: app._add_symmetry(discrete=True))(event)
    assert "axis: expected 3 numbers" in app.messages[-1]
    app.gui_sym_axis.value = "0 0 1"
    app.gui_sym_n.value = 4
    app._action(lambda: app._add_symmetry(discrete=True))(event)
    assert "4-fold" in app.messages[-1] and "symmetries\\[0\\]" in app.gui_problems.content
    assert app._drawn_ghosts[1] is not None  # ghost copies drawn
    app._action(app._quality)(event)
    assert "Views with >= 4 visible keypoints" in app.gui_quality.content
    app._action(lambda: app._preview(rerender=True))(event)
    assert app.messages[-1] == "preview rendered" and "stride 8" in app.gui_preview_info.content
    app.gui_path.value = ""
    app._action(app._save)(event)
    assert "give the file" in app.messages[-1]


def test_edits_from_many_threads_leave_scene_and_state_in_agreement(app):
    rng = np.random.default_rng(0)
    dirs = -eye(app) + rng.normal(size=(60, 3)) * 0.1 * app.diameter

    def tab(chunk):
        for d in chunk:
            app.handle_click(eye(app), d)
            if rng.random() < 0.3:
                app.state.undo()

    threads = [threading.Thread(target=tab, args=(dirs[i::3],)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    app.sync()
    doc = app.state.doc
    assert set(app._drawn) == {k.uid for k in doc.keypoints}
    for k in doc.keypoints:
        np.testing.assert_allclose(app._drawn[k.uid]["sphere"].position, k.xyz)
    assert len(set(doc.names())) == len(doc.keypoints)


def test_autosave_creates_the_file_and_a_restart_resumes_it(tmp_path):
    path = tmp_path / "sub" / "new.json"
    app = start(CAN, keypoints=path, port=0)
    try:
        assert path.exists()  # created at once, before any edit
        app.handle_click(eye(app), -eye(app))
        t0 = time.monotonic()
        while len(json.loads(path.read_text())["keypoints"]) != 1:
            assert time.monotonic() - t0 < 1.0, "the click did not reach the file within a second"
            time.sleep(0.02)
    finally:
        app.stop()
    again = start(CAN, keypoints=path, port=0)
    try:
        assert len(again.state.doc.keypoints) == 1
        assert not again.state.undo()  # the session starts at the file, not before it
        assert any("incomplete" in m for m in again.messages)
    finally:
        again.stop()


def test_bad_input_is_refused_naming_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema_version": 1, "keypoints": [{"name": "a", "xyz": [1, 2]}]}')
    with pytest.raises(kps.KeypointSetError, match=r"(?s)bad\.json.*keypoints\[0\]\.xyz"):
        start(CAN, keypoints=bad, port=0)
    with pytest.raises(MeshError, match="missing.obj: file not found"):
        start(tmp_path / "missing.obj", port=0)


def test_kppaf_author_prints_its_address_and_saves_on_termination(tmp_path):
    out = tmp_path / "can.json"
    proc = subprocess.Popen([sys.executable, "-m", "kppaf_core.cli", "author", str(CAN), "--port", "0",
                             "--keypoints", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        url = None
        for line in proc.stdout:
            if line.startswith("kppaf author:"):
                url = line.split(" on ")[1].split()[0]
                break
        assert url is not None and url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200
        proc.send_signal(signal.SIGTERM)
        rest = proc.communicate(timeout=30)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, rest
    assert f"keypoints saved in {out}" in rest
    assert json.loads(out.read_text())["object"]["name"] == "can"


def test_a_session_whose_saves_failed_ends_in_an_error_not_in_saved(tmp_path, capsys):
    """Every autosave failed (here: the file was made read-only while editing): kppaf author says which save
    failed and exits 2, instead of "keypoints saved in FILE" and 0."""
    from kppaf_core.cli.main import _author_outcome

    out = tmp_path / "can.json"
    app = start(CAN, keypoints=out, port=0, autosave_delay_s=0.0)
    try:
        out.chmod(0o444)
        app.gui_fps_k.value = 8
        app._action(lambda: app._fps(replace=True))(SimpleNamespace(client=None, target=None))
        app.autosaver.flush()
        assert "read-only" in app.autosaver.last_error
    finally:
        app.stop()
    assert _author_outcome(app, out) == 2
    err = capsys.readouterr()
    assert f"the last save to {out} failed" in err.err and "read-only" in err.err and "saved in" not in err.out
    out.chmod(0o644)


def test_one_editor_per_file_and_no_silent_port_change(tmp_path):
    """Two kppaf author on one FILE overwrote each other: the second is refused, naming the first's process;
    an occupied --port is an error (viser moved to the next port without a word), --port 0 picks a free one."""
    out = tmp_path / "can.json"
    first = start(CAN, keypoints=out, port=0)
    try:
        busy = rf"can.json is being edited by another kppaf author \(process {os.getpid()}\)"
        with pytest.raises(OSError, match=busy):
            start(CAN, keypoints=out, port=0)
        second = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "author", str(CAN), "--port", "0",
                                 "--keypoints", str(out)], capture_output=True, text=True, timeout=120,
                                env={**os.environ, "OMP_NUM_THREADS": "1"})
        assert second.returncode == 2 and f"(process {os.getpid()})" in second.stderr, second.stderr
        assert "Traceback" not in second.stderr
        with pytest.raises(OSError, match=rf"port {first.port} on 127.0.0.1 is in use"):
            start(CAN, keypoints=tmp_path / "other.json", port=first.port)
        second = start(CAN, keypoints=tmp_path / "other.json", port=0)  # another file, any free port
        assert second.port != first.port
        second.stop()
    finally:
        first.stop()
    again = start(CAN, keypoints=out, port=0)  # stopped: the file is free again
    again.stop()
    assert not (tmp_path / ".can.json.lock").exists()


def test_one_editor_through_a_symlink_or_a_hard_link(tmp_path):
    """The lock was ``.NAME.lock`` beside the name given while the write followed the link: an editor on
    link.json ran beside the one on kp.json, and its autosave replaced the other's edits. Every name of one
    file now has one editor: a symbolic link (to the file or to its folder) and a hard link are refused,
    also after the first editor has rewritten the file (an atomic rename: a new inode under kp.json)."""
    kp = tmp_path / "kp.json"
    first = start(CAN, keypoints=kp, port=0)  # writes kp.json at once
    try:
        (tmp_path / "link.json").symlink_to("kp.json")
        (tmp_path / "dir").symlink_to(tmp_path, target_is_directory=True)
        os.link(kp, tmp_path / "hard.json")
        for name in ("link.json", "dir/kp.json"):
            with pytest.raises(OSError, match=rf"being edited by another kppaf author \(process {os.getpid()}\)"):
                start(CAN, keypoints=tmp_path / name, port=0)
        with pytest.raises(OSError, match="hard.json is being edited by another kppaf author under another name"):
            start(CAN, keypoints=tmp_path / "hard.json", port=0)
        first.state.add_keypoint([0.0, 0.0, 0.0])
        first.autosaver.flush()  # kp.json replaced: hard.json keeps the old inode, still held
        with pytest.raises(OSError, match="under another name"):
            start(CAN, keypoints=tmp_path / "hard.json", port=0)
        assert not list(tmp_path.glob(".link.json.lock")) and not list(tmp_path.glob(".hard.json.lock"))
    finally:
        first.stop()
    again = start(CAN, keypoints=tmp_path / "link.json", port=0)  # stopped: free under every name
    again.stop()


def test_save_and_export_write_only_in_the_apps_folder(tmp_path):
    """A page (or a slip) cannot make Save or Export write anywhere: only under the folder of --keypoints
    (or --write-dir); a relative name lands there; a symbolic link leading out is refused too."""
    work = tmp_path / "work"
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    app = start(CAN, keypoints=work / "can.json", port=0)
    event = SimpleNamespace(client=None, target=None)
    try:
        app.gui_fps_k.value = 8
        app._action(lambda: app._fps(replace=True))(event)
        app._action(app._default_edges)(event)
        for target in (outside / "x.json", work / ".." / "elsewhere" / "y.json"):
            app.gui_path.value = str(target)
            app._action(app._save)(event)
            assert "outside" in app.messages[-1] and "--write-dir" in app.messages[-1], app.messages[-1]
            app._action(app._export)(event)
            assert "outside" in app.messages[-1]
        (work / "link").symlink_to(outside, target_is_directory=True)
        app.gui_path.value = str(work / "link" / "z.json")
        app._action(app._save)(event)
        assert "outside" in app.messages[-1]
        assert list(outside.iterdir()) == []
        app.gui_path.value = "copy.json"  # relative: in the app's folder
        app._action(app._save)(event)
        assert (work / "copy.json").is_file() and "saved" in app.messages[-1]
    finally:
        app.stop()
    wide = start(CAN, keypoints=work / "can.json", port=0, write_dir=tmp_path)
    try:
        wide.gui_path.value = str(outside / "x.json")
        wide._action(wide._save)(event)
        assert (outside / "x.json").is_file(), wide.messages[-1]
    finally:
        wide.stop()


# -- foreign pages ----------------------------------------------------------------------------------------

def _ws(app: AuthorApp, origin: str | None, host: str = "127.0.0.1"):
    """A websocket to the app with this Origin, its Host header naming ``host`` (the TCP connection goes to
    127.0.0.1 whatever ``host`` says, as after DNS rebinding)."""
    import socket

    import viser
    from websockets.sync.client import connect

    sock = socket.create_connection(("127.0.0.1", app.port), timeout=10)
    return connect(f"ws://{host}:{app.port}/", sock=sock, origin=origin,
                   subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10)


def test_a_foreign_page_cannot_drive_the_app_over_its_websocket(app, tmp_path):
    """Any page the user visits can open ws://127.0.0.1:PORT/; with a foreign Origin (or a foreign Host: DNS
    rebinding) the connection is closed (1008) before one message of the app's state is sent or one of the
    page's is handled. The app's own page (same Origin) is served as before."""
    from websockets.exceptions import ConnectionClosed

    for origin, host in (("http://evil.example", "127.0.0.1"), (f"http://evil.example:{app.port}", "evil.example"),
                         (None, "evil.example"), ("null", "127.0.0.1")):
        with _ws(app, origin, host) as ws:
            received = []
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    received.append(ws.recv(timeout=10))
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008, (origin, host)
            assert received == [], f"{origin}: the app's state reached a foreign page"
    time.sleep(0.5)
    assert not app.server.get_clients()
    saved_before = (tmp_path / "can.json").read_bytes()
    # The app's own page: its Origin is the server's address; the state arrives.
    with _ws(app, f"http://127.0.0.1:{app.port}") as ws:
        assert ws.recv(timeout=10)
    # A client that is no page at all (no Origin) is not a foreign page either.
    with _ws(app, None) as ws:
        assert ws.recv(timeout=10)
    assert (tmp_path / "can.json").read_bytes() == saved_before


def test_keypoint_names_with_html_or_markdown_are_shown_as_text(app):
    """A name such as <img src=...> was rendered as HTML by viser's markdown (the image was fetched); every
    GUI text that quotes a name shows it literally, and a '|' cannot break the keypoint table."""
    from kppaf_app.server import md_escape

    event = SimpleNamespace(client=None, target=None)
    app.gui_fps_k.value = 8
    app._action(lambda: app._fps(replace=True))(event)
    app._action(app._default_edges)(event)
    evil = '<img src="http://evil.example/x.png">|*b*'
    app.state.select(app.state.doc.keypoints[0].uid)
    app.gui_name.value = evil
    app._action(app._rename)(event)
    assert evil in app.state.doc.names()
    assert "renamed" in app.messages[-1] and evil in app.messages[-1], app.messages[-1]
    shown = [app.gui_table.content, app.gui_edges.content, app.gui_status.content]
    for text in shown:
        assert "<img" not in text and "&lt;img" in text, text
    assert md_escape(evil) in app.gui_table.content
    assert md_escape("a|b") == "a\\|b" and md_escape("<b>") == "&lt;b&gt;" and md_escape("kp_1") == "kp\\_1"
    # The table keeps its 5 columns on the renamed row: the '|' is escaped.
    row = next(r for r in app.gui_table.content.splitlines() if "&lt;img" in r)
    assert row.replace("\\|", "").count("|") == 6
