"""The viser layer of ``kppaf author``: draws the :class:`~kppaf_app.state.AuthoringState` and forwards the
browser's events to it. No editing logic lives here.

One state per server, shared by every tab: the scene and the GUI are server-wide in viser, so whatever one
tab does, all tabs see. Every change of the state triggers :meth:`AuthorApp.sync`, which redraws only what
changed (one new sphere and label for a new keypoint).

The object is shown in millimetres, centred (its bounding-box centre at the world origin), under the scene
node ``/object``; picking moves each click's ray through that node's transform into the object frame and
casts it against the full mesh on the server (:mod:`kppaf_app.picking`).
"""

from __future__ import annotations

import dataclasses
import html
import logging
import re
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from kppaf_core.config import LabelConfig
from kppaf_core.hosts import allowed_hosts_for, host_allowed, origin_allowed
from kppaf_core.objects import keypoint_set as kps
from kppaf_core.objects.mesh import check_textures, keypoint_problems, load_mesh
from kppaf_core.evaluation.overlay import PALETTE, edge_colours

from kppaf_app import persist
from kppaf_app.analyses import Analyses
from kppaf_app.evaluation import DEAD_EDGE, Evaluation, EvaluationError, load_evaluation
from kppaf_app.picking import MeshScene, pick_sphere, see_through, transform_from_node
from kppaf_app.preview import (SHOW_OPTIONS, CameraParams, fitting_distance, label_preview, label_sliders,
                               random_camera, render_view)
from kppaf_app.sampling import fps_fill, fps_replace
from kppaf_app.state import (AuthoringState, EditError, Provenance, Symmetry, continuous_symmetry,
                             discrete_symmetry)

log = logging.getLogger(__name__)

MODES = ("add keypoint", "select / drag", "move selected here", "pick edge ends")
UP_AXES = ("+z", "+y", "+x", "-z", "-y", "-x")
SELECTED_RGB = (255, 255, 255)
ANCHOR_RGB = (255, 0, 255)
OUTLINE_RGB = (20, 20, 20)
DEAD_RGB = (230, 25, 75)
NONE = "(none)"
HIDDEN_MODES = ("hide their labels", "dim, labels greyed", "show all alike")
DIM_GREY = np.array([110, 110, 110])


def default_object_name(mesh_path: Path) -> str:
    """The mesh's stem, or its folder's name for generic stems (``textured.obj`` of ``002_master_chef_can``)."""
    return mesh_path.parent.name if mesh_path.stem in ("textured", "mesh", "model", "google_16k") else mesh_path.stem


def _quat_z_to(axis: str) -> np.ndarray:
    """``wxyz`` rotating the object's ``axis`` (e.g. ``"+y"``) onto the world's +z."""
    v = np.zeros(3)
    v["xyz".index(axis[1])] = 1.0 if axis[0] == "+" else -1.0
    z = np.array([0.0, 0.0, 1.0])
    c = float(v @ z)
    if c > 1 - 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    if c < -1 + 1e-9:
        return np.array([0.0, 1.0, 0.0, 0.0])
    w = np.cross(v, z)
    q = np.array([1.0 + c, *w])
    return q / np.linalg.norm(q)


def _parse_vec(text: str, what: str) -> tuple[float, float, float]:
    parts = text.replace(",", " ").split()
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise EditError(f"{what}: expected 3 numbers, got {text!r}") from None
    if len(vals) != 3:
        raise EditError(f"{what}: expected 3 numbers, got {text!r}")
    return (vals[0], vals[1], vals[2])



_MD_SPECIAL = re.compile(r"([\\`*_{}\[\]()#+\-.!|~>])")


def md_escape(text: object) -> str:
    """User text (keypoint names, messages that quote them) as literal text in viser's markdown: HTML
    escaped (a name such as ``<img src=...>`` is shown, never rendered or fetched) and markdown punctuation
    backslash-escaped (a ``|`` cannot break a table, a ``*`` cannot start emphasis)."""
    return _MD_SPECIAL.sub(r"\\\1", html.escape(str(text), quote=False))


def support_rgb(support: float | None, evaluated: bool) -> tuple[int, int, int]:
    """An edge's colour by its PAF support: red under the dead-edge line, amber below 0.25, green above;
    grey when not evaluated or without instances."""
    if not evaluated or support is None:
        return (150, 150, 150)
    if support < DEAD_EDGE:
        return (230, 25, 75)
    return (255, 170, 0) if support < 0.25 else (60, 180, 75)


def error_rgb(err_px: float | None) -> tuple[int, int, int]:
    """A keypoint's colour by its median 2D error: green up to 5 px, amber up to 15 px, red beyond; grey
    when never measured."""
    if err_px is None:
        return (150, 150, 150)
    return (60, 180, 75) if err_px <= 5.0 else (255, 170, 0) if err_px <= 15.0 else (230, 25, 75)


def foresight_consequence() -> str:
    from kppaf_core.objects.foresight import DECLARE_CONSEQUENCE

    return DECLARE_CONSEQUENCE


def _check_port_free(host: str, port: int) -> None:
    """viser moves to the next free port without a word: "restarting" while the old server runs would make
    two editors of one file. An occupied port is an error instead (port 0 picks a free one)."""
    import socket

    family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((host.strip("[]"), port))
        except OSError as err:
            raise OSError(f"port {port} on {host} is in use ({err.strerror}): another kppaf author or server "
                          "runs there; stop it, or choose another --port (--port 0: any free one)") from None


def guard_websocket(server: Any, allowed_hosts: Sequence[str]) -> None:
    """Refuse websocket connections from foreign pages: any site the user visits can open
    ``ws://127.0.0.1:PORT/``, and through the websocket press Save with any file name. A connection whose
    ``Host`` is not an allowed name (DNS rebinding) or whose ``Origin`` is not the server's own address (see
    ``kppaf_core.hosts``) is closed (code 1008) before viser handles any of its messages.

    viser has no hook for the handshake, so this checks the connection viser keeps per client
    (``WebsockServer._live_connections``) in the first connect callback, ahead of viser's own (pinned by
    ``tests/app/test_server.py``, which drives the protocol with a foreign Origin).
    """
    ws = server._websock_server

    async def refuse_foreign(conn: Any) -> None:
        live = ws._live_connections.get(conn.client_id)
        if live is None:
            return
        headers = live.request.headers
        hosts, origins = headers.get_all("Host"), headers.get_all("Origin")
        host, origin = (hosts or [""])[0], (origins or [None])[0]
        if (len(hosts) == 1 and len(origins) <= 1 and host_allowed(host, allowed_hosts)
                and origin_allowed(origin, host, allowed_hosts)):
            return
        log.warning("refused a websocket connection from Origin %r with Host %r: not this server's page",
                    origin, host)
        await live.close(1008, "kppaf author accepts connections from its own page only")

    ws._client_connect_cb.insert(0, refuse_foreign)

class AuthorApp:
    """The authoring server: a viser server, the shared state, autosave.

    Use :func:`start` to make one; ``url`` is its address, ``stop()`` ends it (writing pending autosaves).
    """

    def __init__(self, mesh_path: Path | str, *, keypoints: Path | str | None = None, host: str = "127.0.0.1",
                 port: int = 8080, units: str = "auto", autosave_delay_s: float = 0.25,
                 write_dir: Path | str | None = None, evaluation: Path | str | None = None,
                 display_texture_px: int | None = 2048, background: bool = True):
        t_start = time.perf_counter()
        self.startup_s: dict[str, float] = {}  # where the start-up time went (kppaf bench --only author)

        def lap(what: str) -> None:
            nonlocal t_start
            now = time.perf_counter()
            self.startup_s[what] = now - t_start
            t_start = now

        import viser
        lap("import viser")

        # Save and Export (file names typed in the page) write under this folder only: the folder of the
        # keypoint file, else the one the app was started in, unless the command line names another.
        base = write_dir if write_dir is not None else (Path(keypoints).parent if keypoints is not None else Path.cwd())
        self.write_dir = Path(base).expanduser().resolve()

        mesh_path = Path(mesh_path)
        # An OBJ's texture takes most of the start-up (decoding a 4096 px PNG, trimesh copying it): the
        # geometry is loaded first and shown, the texture follows in the background (its files are checked
        # now, so that a missing texture is still an error at start).
        self._texture_later = background and mesh_path.suffix.lower() == ".obj"
        self._display_texture_px = display_texture_px
        if self._texture_later:
            check_textures(mesh_path)
        self.loaded = load_mesh(mesh_path, units, geometry_only=self._texture_later)  # MeshError names the file
        lap("mesh load" + (" (geometry; the texture follows)" if self._texture_later else ""))
        self.mesh = MeshScene.prepare(self.loaded, display_texture_px=display_texture_px)
        lap("mesh prepare (ray caster, display copy)")
        self.diameter = self.mesh.diameter_mm
        self.radius = 0.02 * self.diameter  # keypoint spheres, mm
        self.state = AuthoringState(object_name=default_object_name(mesh_path),
                                    symmetry_tol_mm=max(1.0, 0.01 * self.diameter))
        self.keypoints_path = None if keypoints is None else Path(keypoints)
        if port != 0:
            _check_port_free(host, port)
        self._lock = None if self.keypoints_path is None else persist.EditLock(self.keypoints_path)
        self.messages: list[str] = []  # what the status line shows, newest last
        loaded_problems: list[str] = []
        if self.keypoints_path is not None and self.keypoints_path.exists():
            loaded_problems = self._load_file(self.keypoints_path)
            self.state.clear_history()
        self.evaluation: Evaluation | None = None
        self._evaluation_xyz: dict[int, tuple] = {}  # uid -> xyz when the evaluation was loaded
        if evaluation is not None:  # before the server starts: a malformed file stops kppaf author (exit 2)
            loaded_problems.append(self._read_evaluation(Path(evaluation)))
        self.autosaver = None
        self._backups = persist.Backups()  # the .bak is the file as it was before this session's first write
        if self.keypoints_path is not None:
            self.autosaver = persist.Autosaver(self.state, self.keypoints_path, self.loaded,
                                               delay_s=autosave_delay_s,
                                               saved=self.keypoints_path.exists(), lock=self._lock,
                                               backups=self._backups)
            self.autosaver.flush()  # a new FILE exists from the start

        self._view_lock = threading.RLock()
        self._drawn: dict[int, dict[str, Any]] = {}
        self._drawn_edges: Any = None
        self._drawn_ghosts: Any = None
        self._drawn_revision = -1
        self._drag_gesture = 0
        self._suggestions: list = []
        self._drawn_axes: tuple | None = None
        self._generation = 0
        self._remedy_key: tuple | None = None
        self._remedy_buttons: list = []
        self._accept_key: tuple | None = None
        self._accept_buttons: list = []
        self._hidden: frozenset[int] = frozenset()  # keypoints (uids) the last moved camera cannot see
        self._camera_eye: np.ndarray | None = None
        self.analyses = Analyses(self.loaded.mesh, self.diameter, quality=self._background_quality,
                                 on_change=self._analyses_changed,
                                 first=self._load_texture if self._texture_later else None)
        self._preview_cache: tuple | None = None
        self._preview_params = CameraParams()
        self._preview_params = dataclasses.replace(
            self._preview_params, distance_mm=fitting_distance(self._preview_params, self.diameter))

        try:
            self.server = viser.ViserServer(host=host, port=port, label="kppaf author", verbose=False)
            guard_websocket(self.server, allowed_hosts_for(host))
            lap("viser server")
            self._build_gui()
            lap("GUI")
            self._build_scene()
            lap("scene (mesh and texture upload)")
        except BaseException:
            if self.autosaver is not None:
                self.autosaver.close()
            if self._lock is not None:
                self._lock.release()
            raise
        self.state.subscribe(lambda _rev: self.sync())
        if self.autosaver is not None:
            self.autosaver.on_write = lambda: setattr(self.gui_file, "content", self._file_status())
        if self.mesh.decimated:
            self._say(f"display decimated to {len(self.mesh.display.faces):,} faces; picking uses all "
                      f"{len(self.loaded.mesh.faces):,}")
        for p in loaded_problems:
            self._say(p)
        if self.evaluation is not None:
            self.gui_eval_colour.value = True
        self.sync(force=True)
        lap("first draw")
        if background:
            self.analyses.start()  # symmetries, foresight and quality fill in after the GUI is up

    # -- lifecycle -------------------------------------------------------------------------------------

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{self.port}/"

    def stop(self) -> None:
        """Write pending autosaves and stop the server."""
        if self.analyses.started:
            self.analyses.wait(10.0)  # a search still running would draw on a stopped server
        if self.autosaver is not None:
            self.autosaver.close()
        self.server.stop()
        if self._lock is not None:
            self._lock.release()

    # -- files -----------------------------------------------------------------------------------------

    def _load_file(self, path: Path) -> list[str]:
        """Load a keypoint set (a complete one, or a draft the autosave wrote); returns warnings."""
        data, problems = persist.load_draft(path)  # KeypointSetError for malformed files
        self.state.load(data)
        warnings = [f"{path.name} is incomplete: {p}" for p in problems]
        if not problems:
            ks = kps.KeypointSet.model_validate(data)
            warnings += [f"{path.name}: {p}" for p in keypoint_problems(ks, self.loaded, tol_mm=1.0)]
        return warnings

    # -- scene -----------------------------------------------------------------------------------------

    def _build_scene(self) -> None:
        scene = self.server.scene
        d = self.diameter
        self.obj_node = scene.add_frame("/object", show_axes=False)
        self._set_up_axis("+z")
        self._show_mesh()
        scene.add_frame("/object/axes", axes_length=0.35 * d, axes_radius=0.006 * d, origin_radius=0.012 * d)
        for i, name in enumerate("xyz"):
            tip = np.zeros(3)
            tip[i] = 0.37 * d
            scene.add_label(f"/object/axes/label_{name}", f"{name} (object frame, mm)" if i == 0 else name,
                            position=tuple(tip), anchor="top-left")
        cam = self.server.initial_camera
        cam.position = (0.9 * d, -0.9 * d, 0.6 * d)
        cam.look_at = (0.0, 0.0, 0.0)
        cam.near = d / 200
        cam.far = d * 100
        scene.on_click()(self._on_scene_click)

        @self.server.on_client_connect
        def _(client) -> None:
            client.camera.near = d / 200
            client.camera.far = d * 100

            @client.camera.on_update
            def _(camera) -> None:
                self._camera_moved(np.asarray(camera.position, dtype=np.float64))

    def _show_mesh(self) -> None:
        """The display mesh, opaque or see-through (the edges inside the object show)."""
        shown = self.mesh.display
        if not hasattr(self, "gui_see_through") or self.gui_see_through.value:
            shown = see_through(shown)
        self.server.scene.add_mesh_trimesh("/object/mesh", shown)

    def _set_up_axis(self, axis: str) -> None:
        q = _quat_z_to(axis)
        self.obj_node.wxyz = q
        R = transform_from_node(np.zeros(3), q)[:3, :3]
        self.obj_node.position = -R @ self.mesh.centre_mm  # the bounding-box centre at the world origin

    def T_world_obj(self) -> np.ndarray:
        """The object node's transform as the scene has it (what picking must undo)."""
        node = self.obj_node
        return transform_from_node(np.asarray(node.position), np.asarray(node.wxyz), getattr(node, "scale", 1.0))

    def _colour(self, index: int) -> tuple[int, int, int]:
        return tuple(int(c) for c in PALETTE[index % len(PALETTE)])

    def sync(self, force: bool = False) -> None:
        """Draw the current state: scene nodes and GUI. Only what changed is sent."""
        with self._view_lock:
            snap = self.state.snapshot()
            if snap.revision == self._drawn_revision and not force:
                return
            self._drawn_revision = snap.revision
            scene = self.server.scene
            doc = snap.doc
            live = set()
            hidden_mode = self.gui_hidden.value if hasattr(self, "gui_hidden") else HIDDEN_MODES[0]
            errs = self._keypoint_errors(doc)
            for i, kp in enumerate(doc.keypoints):
                live.add(kp.uid)
                hidden = kp.uid in self._hidden and hidden_mode != HIDDEN_MODES[2]
                colour = self._colour(i) if errs is None else errs[i][1]
                if hidden:  # behind the surface from the last moved camera: dimmed
                    colour = tuple(int(c) for c in (0.35 * np.asarray(colour) + 0.65 * DIM_GREY))
                if kp.uid == snap.selected:
                    colour = SELECTED_RGB
                if kp.uid == snap.edge_anchor:
                    colour = ANCHOR_RGB
                radius = self.radius * (1.35 if kp.uid == snap.selected else 1.0)
                text = kp.name
                if errs is not None and errs[i][0]:
                    text = f"{kp.name}: {errs[i][0]}"
                if hidden and hidden_mode == HIDDEN_MODES[1]:
                    text = f"({text}, hidden)"
                label_visible = not (hidden and hidden_mode == HIDDEN_MODES[0])
                drawn = self._drawn.get(kp.uid)
                if drawn is None:
                    sphere = scene.add_icosphere(f"/object/kp/{kp.uid}", radius=radius, color=colour,
                                                 subdivisions=2, position=kp.xyz)
                    label = scene.add_label(f"/object/kp/{kp.uid}/label", text, position=(0.0, 0.0, 0.0),
                                            anchor="bottom-left", visible=label_visible)
                    sphere.on_drag("left")(self._drag_handler(kp.uid))
                    self._drawn[kp.uid] = {"sphere": sphere, "label": label, "xyz": kp.xyz, "name": text,
                                           "colour": colour, "radius": radius, "visible": label_visible}
                    continue
                if drawn["xyz"] != kp.xyz:
                    drawn["sphere"].position = kp.xyz
                    drawn["xyz"] = kp.xyz
                if drawn["name"] != text:
                    drawn["label"].text = text
                    drawn["name"] = text
                if drawn["visible"] != label_visible:
                    drawn["label"].visible = label_visible
                    drawn["visible"] = label_visible
                if drawn["colour"] != colour:
                    drawn["sphere"].color = colour
                    drawn["colour"] = colour
                if drawn["radius"] != radius:
                    drawn["sphere"].radius = radius
                    drawn["radius"] = radius
            for uid in [u for u in self._drawn if u not in live]:
                self._drawn.pop(uid)["sphere"].remove()
            fs = self.foresight(doc)
            self._sync_edges(doc, fs)
            self._sync_ghosts(doc)
            self._sync_axes(doc)
            self._sync_gui(snap)
            self._sync_foresight(doc, fs)
            self._sync_evaluation(doc)

    def foresight(self, doc=None):
        """The training foresight of the document (None until the shape's symmetries are known)."""
        doc = self.state.doc if doc is None else doc
        try:
            return self.analyses.foresight(doc.xyz(), doc.edge_indices(), doc.discrete_transforms(), doc.continuous())
        except ValueError:
            return None

    def _edge_highlight(self, doc) -> tuple[int, int] | None:
        """The edge whose ends the Edges tab's From and To name (the selected edge), as uids."""
        if not hasattr(self, "gui_edge_a"):
            return None
        try:
            a, b = self._uid_by_name(self.gui_edge_a.value), self._uid_by_name(self.gui_edge_b.value)
        except EditError:
            return None
        if a is None or b is None:
            return None
        return next(((x, y) for x, y in doc.edges if {x, y} == {a, b}), None)

    def _edge_rgb(self, doc, fs) -> list[tuple[int, int, int]]:
        """Per-edge colour: the PAF legend's (one hue per edge), or the evaluation's PAF support."""
        edges = doc.edge_indices()
        colours = edge_colours(len(edges))
        if self.evaluation is not None and self.evaluation.edge_support and self._colour_by_evaluation():
            return [support_rgb(self.evaluation.support(a, b), self.evaluation.evaluated(a, b)) for a, b in edges]
        return colours

    def _sync_edges(self, doc, fs=None) -> None:
        """Edges as thick lines in the PAF legend's per-edge colours over a dark outline (seen on any
        texture); a dead edge (foresight) has a red outline and a label, the selected edge is white."""
        dead = tuple(fs.dead_edges) if fs is not None else ()
        sel = self._edge_highlight(doc)
        colours = self._edge_rgb(doc, fs)
        key = (doc.edges, tuple((k.uid, k.xyz) for k in doc.keypoints), dead, sel, tuple(colours))
        if self._drawn_edges is not None and self._drawn_edges[0] == key:
            return
        if self._drawn_edges is not None:
            for h in self._drawn_edges[1]:
                h.remove()
        handles = []
        self._generation += 1
        g = self._generation  # fresh names: a node removed and added again under one name may not show
        if doc.edges:
            scene = self.server.scene
            xyz = {k.uid: k.xyz for k in doc.keypoints}
            pts = np.array([[xyz[a], xyz[b]] for a, b in doc.edges], dtype=np.float32)  # (E, 2, 3)
            if dead:  # a wide red band under the dead ones
                handles.append(scene.add_line_segments(f"/object/edges/dead_{g}", pts[list(dead)], DEAD_RGB,
                                                       thickness=18.0, thickness_units="screen"))
            handles.append(scene.add_line_segments(f"/object/edges/outline_{g}", pts, OUTLINE_RGB,
                                                   thickness=11.0, thickness_units="screen"))
            fill = np.array(colours, np.uint8)
            if sel is not None:
                j = doc.edges.index(sel)
                fill[j] = SELECTED_RGB
            handles.append(scene.add_line_segments(f"/object/edges/fill_{g}", pts, np.repeat(fill[:, None], 2, 1),
                                                   thickness=6.0, thickness_units="screen"))
            for j in dead:
                handles.append(scene.add_label(f"/object/edges/dead_{g}/label_{j}", f"edge {j}: dead",
                                               position=tuple(pts[j].mean(axis=0).tolist()), anchor="center-center"))
        self._drawn_edges = (key, handles) if handles else None

    def _sync_ghosts(self, doc) -> None:
        show = self.gui_ghosts.value if hasattr(self, "gui_ghosts") else True
        key = (doc.symmetries, tuple(k.xyz for k in doc.keypoints), show)
        if self._drawn_ghosts is not None and self._drawn_ghosts[0] == key:
            return
        if self._drawn_ghosts is not None and self._drawn_ghosts[1] is not None:
            self._drawn_ghosts[1].remove()
        handle = None
        xyz = doc.xyz()
        if show and doc.symmetries and len(xyz):
            pts, cols = [], []
            for s in doc.symmetries:
                for T in s.check_transforms():
                    pts.append(xyz @ T[:3, :3].T + T[:3, 3])
                    cols.append([self._colour(i) for i in range(len(xyz))])
            handle = self.server.scene.add_point_cloud(
                "/object/ghosts", np.concatenate(pts).astype(np.float32),
                np.concatenate(cols).astype(np.uint8), point_size=0.6 * self.radius, point_shape="circle",
                precision="float32")
        self._drawn_ghosts = (key, handle)

    def _sync_axes(self, doc) -> None:
        """The shape's symmetry axes (the suggestions) drawn through the object: declared ones green,
        the others orange, each labelled with its number in the Symmetries tab."""
        sug = self.analyses.suggestions or []
        declared = self.foresight(doc)
        declared_by = {e.suggestion: e.declared for e in declared.effects} if declared is not None else {}
        key = (tuple(id(x) for x in sug), tuple(sorted(declared_by.items())))
        if self._drawn_axes is not None and self._drawn_axes[0] == key:
            return
        if self._drawn_axes is not None:
            for h in self._drawn_axes[1]:
                h.remove()
        handles = []
        self._generation += 1
        gen = self._generation
        half = 0.6 * self.diameter
        for i, g in enumerate(sug):
            ends = np.array([[g.offset - half * g.axis, g.offset + half * g.axis]], dtype=np.float32)  # (1, 2, 3)
            rgb = (60, 180, 75) if declared_by.get(i) else (245, 130, 48)
            handles.append(self.server.scene.add_line_segments(f"/object/sym_axes/{gen}_{i}", ends, rgb, thickness=2.5,
                                                               thickness_units="screen"))
            what = "continuous" if g.kind == "continuous" else f"{g.n}-fold"
            handles.append(self.server.scene.add_label(
                f"/object/sym_axes/{gen}_{i}/label", f"S{i + 1} {what}{' (declared)' if declared_by.get(i) else ''}",
                position=tuple(ends[0, 1].tolist()), anchor="bottom-center"))
        self._drawn_axes = (key, handles)

    def _analyses_changed(self) -> None:
        """From the analyses' thread: the progress note, then everything that reads their results."""
        if not hasattr(self, "gui_progress"):
            return
        a = self.analyses
        with self._view_lock:
            self.gui_progress.content = f"*{md_escape(a.progress)}*"
            if a.done and a.quality_text is not None and not self.gui_quality.content:
                self.gui_quality.content = a.quality_text
            if a.done:
                self._show_suggestions()
                self.sync(force=True)

    def _load_texture(self) -> None:
        """The background's first step: the full mesh with its texture, for the view and the preview
        (picking keeps the same geometry)."""
        full = load_mesh(self.loaded.path, self.loaded.file_units)
        scene = MeshScene.prepare(full, display_texture_px=self._display_texture_px)
        geo = self.loaded.mesh
        same = (full.mesh.faces.shape == geo.faces.shape
                and np.allclose(full.mesh.vertices[full.mesh.faces], geo.vertices[geo.faces]))
        with self._view_lock:
            # Picking and saved faces stay on the same triangles: the textured mesh replaces the geometry
            # only where its faces are the same (trimesh keeps an OBJ's face order either way).
            self.mesh = scene if same else dataclasses.replace(self.mesh, display=scene.display)
            self._show_mesh()
            self._preview_cache = None

    def _background_quality(self) -> str:
        doc = self.state.doc
        if len(doc.keypoints) < 2:
            raise ValueError("the quality report needs at least 2 keypoints (Compute quality report)")
        return self._quality_text(doc, int(self.gui_views.value) if hasattr(self, "gui_views") else 256)

    def _camera_moved(self, eye_world: np.ndarray) -> None:
        """Which keypoints the camera that moved last cannot see (a ray from it meets the surface first):
        they are dimmed and their labels hidden or greyed."""
        self._camera_eye = eye_world
        hidden = self._hidden_from(eye_world)
        if hidden != self._hidden:
            self._hidden = hidden
            self.sync(force=True)

    def _hidden_from(self, eye_world: np.ndarray) -> frozenset[int]:
        doc = self.state.doc
        if not doc.keypoints:
            return frozenset()
        T = self.T_world_obj()
        M = T[:3, :3]
        scale = float(np.cbrt(np.linalg.det(M)))
        eye = (M / scale).T @ (eye_world - T[:3, 3]) / scale  # the camera in the object frame, mm
        xyz = doc.xyz()
        d = xyz - eye
        dist = np.linalg.norm(d, axis=1)
        ray_idx, _, s = self.mesh.model.first_hits(eye, d / dist[:, None])
        first = np.full(len(xyz), np.inf)
        first[ray_idx] = s
        tol = 0.01 * self.diameter
        return frozenset(k.uid for k, f, L in zip(doc.keypoints, first, dist) if f < L - tol)

    # -- training foresight and evaluation -------------------------------------------------------------

    def _sync_foresight(self, doc, fs) -> None:
        if not hasattr(self, "gui_foresight"):
            return
        names = doc.names()
        if fs is None:
            self.gui_foresight.content = ("Waiting for the shape's symmetries (see the note above)."
                                          if not self.analyses.done else "The foresight needs keypoints and edges.")
            self._set_remedies(())
            return
        if not fs.effects:
            self.gui_foresight.content = "The shape has no symmetry: no edge is dead, no keypoint is confusable."
            self._set_remedies(())
            return
        # The command's table, narrowed to the panel: the symmetry by its turn and axis, what it kills.
        table = ["| S | symmetry | declared | edges reversed | confusable |", "|---|---|---|---|---|"]
        for e, r in zip(fs.effects, fs.rows(names)):
            table.append(f"| S{e.suggestion + 1} | {md_escape(e.label.split(' through')[0])} | "
                         f"{r['declared']} | {md_escape(', '.join(map(str, e.reversed_edges)) or 'none')} | "
                         f"{md_escape(r['confusable keypoints'])} |")
        head = (f"**Dead unless declared: edge(s) {', '.join(map(str, fs.dead_edges))}** (banded red in the view)"
                if fs.dead_edges else "**No dead edge.**")
        self.gui_foresight.content = head + "\n\n" + "\n".join(table)
        remedies = []
        if fs.dead_edges:
            for e in fs.undeclared_with_dead_edges():
                remedies.append(("declare", e.suggestion, f"Declare S{e.suggestion + 1} ({e.label.split(' through')[0]})"))
            if fs.proposed_edges is not None:
                remedies.append(("edges", fs.proposed_edges, "Use the proposed edge graph (no dead edge)"))
        self._set_remedies(tuple(dict.fromkeys(remedies)))
        text = []
        if fs.dead_edges:
            text.append(f"Declaring a symmetry: {foresight_consequence()}.")
            if fs.proposed_edges is not None:
                text.append("The proposed graph: " + ", ".join(f"{md_escape(names[a])}-{md_escape(names[b])}"
                                                               for a, b in fs.proposed_edges)
                            + f" ({len(fs.proposed_edges)} edges, connected, none reversed, short ones first).")
            else:
                text.append(f"No edge graph avoids them: {md_escape(fs.why_no_proposal)}.")
        self.gui_remedy_text.content = "  \n".join(text)

    def _set_remedies(self, remedies: tuple) -> None:
        """One button per remedy (rebuilt only when the remedies change)."""
        key = tuple((kind, arg if kind == "declare" else tuple(arg)) for kind, arg, _ in remedies)
        if key == self._remedy_key:
            return
        self._remedy_key = key
        for b in self._remedy_buttons:
            b.remove()
        self._remedy_buttons = []
        with self.gui_remedies:
            for kind, arg, label in remedies:
                b = self.server.gui.add_button(label, color="red" if kind == "declare" else "green")
                if kind == "declare":
                    b.on_click(self._action(lambda i=arg: self._declare(i)))
                else:
                    b.on_click(self._action(lambda edges=arg: self._use_edges(edges)))
                self._remedy_buttons.append(b)

    def _declare(self, index: int) -> str:
        sug = self.analyses.suggestions or []
        if not 0 <= index < len(sug):
            raise EditError(f"no shape symmetry S{index + 1}")
        s = self._suggestion_to_symmetry(sug[index])
        self.state.add_symmetry(s)
        return f"declared S{index + 1}: {s.label()} ({foresight_consequence()})"

    def _use_edges(self, edges) -> str:
        uids = [k.uid for k in self.state.doc.keypoints]
        self.state.set_edges([(uids[a], uids[b]) for a, b in edges])
        return f"edge graph replaced by the proposed one ({len(edges)} edges, none dead); Undo brings the old one back"

    def _colour_by_evaluation(self) -> bool:
        return hasattr(self, "gui_eval_colour") and bool(self.gui_eval_colour.value)

    def _keypoint_errors(self, doc) -> list[tuple[str, tuple[int, int, int]]] | None:
        """Per keypoint (label suffix, colour) from the loaded evaluation's median 2D errors, or None."""
        ev = self.evaluation
        if ev is None or ev.keypoint_err_px is None or not self._colour_by_evaluation():
            return None
        out = []
        for i, kp in enumerate(doc.keypoints):
            err = ev.keypoint_err_px[i] if i < len(ev.keypoint_err_px) else None
            text = "no error measured" if err is None else f"{err:.1f} px"
            if self._changed_since_evaluation(kp):
                text += ", changed since the evaluation"
            out.append((text, error_rgb(err)))
        return out

    def _changed_since_evaluation(self, kp) -> bool:
        before = self._evaluation_xyz.get(kp.uid)
        return before is None or float(np.linalg.norm(np.subtract(before, kp.xyz))) > 1e-6

    def _load_evaluation(self, folder: Path) -> str:
        msg = self._read_evaluation(folder)
        self.gui_eval_colour.value = True
        self.sync(force=True)
        return msg

    def _read_evaluation(self, folder: Path) -> str:
        """Read an evaluation folder for the current set; remembers the keypoints as they are now (a
        keypoint moved later is "changed since the evaluation")."""
        doc = self.state.doc
        try:
            ev = load_evaluation(folder, obj_id=doc.obj_id, n_keypoints=len(doc.keypoints))
        except EvaluationError as err:
            raise EditError(str(err)) from None
        self.evaluation = ev
        self._evaluation_xyz = {k.uid: k.xyz for k in doc.keypoints}
        what = []
        if ev.edge_support:
            what.append(f"PAF support of {len(ev.edge_support)} edges")
        if ev.keypoint_err_px is not None:
            what.append(f"2D errors of {len(ev.keypoint_err_px)} keypoints")
        return f"loaded the evaluation {ev.folder}" + (f": {', '.join(what)}" if what else ": nothing to show") + (
            f" ({len(ev.notes)} note(s) in the Evaluation tab)" if ev.notes else "")

    def _sync_evaluation(self, doc) -> None:
        if not hasattr(self, "gui_evaluation"):
            return
        ev = self.evaluation
        if ev is None:
            self.gui_evaluation.content = ("No evaluation loaded: give the folder `kppaf eval --out` wrote (File tab, "
                                           "or `kppaf author --evaluation DIR`).")
            return
        names = doc.names()
        lines = [f"Evaluation: {md_escape(ev.folder)}" + (f", object {ev.obj_id}" if ev.obj_id is not None else "")]
        lines += [f"- {md_escape(n)}" for n in ev.notes]
        if ev.edge_support:
            lines += ["", f"**PAF support per edge** (median over {ev.edge_instances or '?'} instances; under "
                      f"{DEAD_EDGE:g}: not learnt)", "", "| # | edge | support | |", "|---:|---|---:|---|"]
            for j, (a, b) in enumerate(doc.edge_indices()):
                v = ev.support(a, b)
                state = ("not in the evaluation" if not ev.evaluated(a, b) else "no instance" if v is None
                         else "NOT LEARNT" if v < DEAD_EDGE else "learnt")
                lines.append(f"| {j} | {md_escape(names[a])}-{md_escape(names[b])} | "
                             f"{'-' if v is None else f'{v:.2f}'} | {state} |")
        if ev.keypoint_err_px is not None:
            lines += ["", f"**Median 2D error per keypoint** ({ev.keypoint_instances or '?'} instances)", "",
                      "| # | keypoint | error (px) | |", "|---:|---|---:|---|"]
            for i, kp in enumerate(doc.keypoints):
                err = ev.keypoint_err_px[i] if i < len(ev.keypoint_err_px) else None
                mark = "changed since the evaluation" if self._changed_since_evaluation(kp) else ""
                lines.append(f"| {i} | {md_escape(kp.name)} | {'-' if err is None else f'{err:.1f}'} | {mark} |")
        self.gui_evaluation.content = "\n".join(lines)

    # -- events from the scene -------------------------------------------------------------------------

    def _on_scene_click(self, event) -> None:
        try:
            self.handle_click(np.asarray(event.ray_origin), np.asarray(event.ray_direction))
        except EditError as err:
            self._say(str(err), client=event.client, error=True)

    def handle_click(self, ray_origin: np.ndarray, ray_direction: np.ndarray) -> str:
        """A click's ray (viser world frame): select the keypoint it meets first, else act on the surface
        point according to the click mode. Returns what happened."""
        T = self.T_world_obj()
        hit = self.mesh.picker.pick(ray_origin, ray_direction, T)
        doc = self.state.doc
        sphere = pick_sphere(ray_origin, ray_direction, doc.xyz(), self.radius * 1.35, T)
        mode = self.gui_mode.value
        if sphere is not None and (hit is None or sphere[1] <= hit.distance + 2 * self.radius):
            uid = doc.keypoints[sphere[0]].uid
            if mode == "pick edge ends":
                msg = self.state.pick_for_edge(uid)
            else:
                self.state.select(uid)
                msg = f"selected {doc.keypoints[sphere[0]].name}"
            self._say(msg)
            return msg
        if hit is None:
            return "missed the object"
        if mode == "add keypoint":
            self.state.add_keypoint(hit.xyz_obj, face=hit.face, barycentric=hit.barycentric)
            msg = f"added {self.state.doc.keypoints[-1].name} at [{self._fmt(hit.xyz_obj)}] mm"
        elif mode == "move selected here":
            uid = self.state.selected
            if uid is None:
                raise EditError("select a keypoint first (click it), then click where it should go")
            self.state.move_keypoint(uid, hit.xyz_obj, face=hit.face, barycentric=hit.barycentric)
            msg = f"moved {self.state.doc.keypoint(uid).name} to [{self._fmt(hit.xyz_obj)}] mm"
        else:
            self.state.select(None)
            msg = "selection cleared"
        self._say(msg)
        return msg

    @staticmethod
    def _fmt(xyz: np.ndarray) -> str:
        return " ".join(f"{v:.1f}" for v in np.asarray(xyz).reshape(3))

    def _drag_handler(self, uid: int) -> Callable:
        def on_drag(event) -> None:
            if event.phase == "start":
                self._drag_gesture += 1
                try:
                    self.state.select(uid)
                except EditError:
                    return
                return
            if event.phase == "end":
                self.state.end_gesture()
                return
            origin = np.asarray(event.client.camera.position, dtype=np.float64)
            direction = np.asarray(event.end_position, dtype=np.float64) - origin
            if np.linalg.norm(direction) < 1e-9:
                return
            hit = self.mesh.picker.pick(origin, direction, self.T_world_obj())
            if hit is None:
                return  # dragged off the object: the keypoint stays on the surface where it was
            try:
                self.state.move_keypoint(uid, hit.xyz_obj, face=hit.face, barycentric=hit.barycentric,
                                         coalesce=f"drag-{uid}-{self._drag_gesture}")
            except EditError:
                pass  # deleted by another tab mid-drag

        return on_drag

    # -- GUI -------------------------------------------------------------------------------------------

    def _say(self, msg: str, *, client=None, error: bool = False) -> None:
        """Show a message in the shared status line (and as a notification to the client that caused an
        error)."""
        log.info("%s", msg)
        self.messages.append(msg)
        del self.messages[:-3]
        if hasattr(self, "gui_status"):
            self.gui_status.content = "  \n".join(
                f"**{md_escape(m)}**" if i == len(self.messages) - 1 else md_escape(m)
                for i, m in enumerate(self.messages))
        if error and client is not None:
            client.add_notification("kppaf author", msg, color="red", auto_close_seconds=8.0)

    def _action(self, fn: Callable[[], str | None]) -> Callable:
        """A GUI callback: run ``fn`` and report what it says, or its error, in the status line."""
        def callback(event) -> None:
            try:
                msg = fn()
            except (EditError, kps.KeypointSetError, ValueError, OSError) as err:
                self._say(f"error: {err}", client=event.client, error=True)
                return
            if msg:
                self._say(msg)

        return callback

    def _user_update(self, fn: Callable[[Any], str | None]) -> Callable:
        """An ``on_update`` callback that ignores the updates ``sync`` makes itself (no client)."""
        def callback(event) -> None:
            if event.client is None:
                return
            try:
                msg = fn(event.target.value)
            except (EditError, ValueError) as err:
                self._say(f"error: {err}", client=event.client, error=True)
                return
            if msg:
                self._say(msg)

        return callback

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large")
        self.gui_status = gui.add_markdown("Click on the object to add a keypoint.")
        self.gui_progress = gui.add_markdown("*the shape's symmetries and the quality report follow in a moment*")
        self.gui_problems_summary = gui.add_markdown("")
        with gui.add_folder("Warnings", expand_by_default=False):
            self.gui_problems = gui.add_markdown("")
        with gui.add_folder("Edit"):
            self.gui_mode = gui.add_dropdown("Click", MODES, initial_value=MODES[0],
                                             hint="What a click on the surface does; a click on a keypoint "
                                                  "selects it (or picks it as an edge end). Drag a keypoint "
                                                  "to slide it along the surface.")
            self.gui_undo = gui.add_button("Undo", disabled=True)
            self.gui_redo = gui.add_button("Redo", disabled=True)
            self.gui_undo.on_click(self._action(lambda: "undone" if self.state.undo() else "nothing to undo"))
            self.gui_redo.on_click(self._action(lambda: "redone" if self.state.redo() else "nothing to redo"))
        tabs = gui.add_tab_group()
        with tabs.add_tab("Keypoints"):
            self._build_keypoints_tab(gui)
        with tabs.add_tab("Edges"):
            self._build_edges_tab(gui)
        with tabs.add_tab("Foresight"):
            self._build_foresight_tab(gui)
        with tabs.add_tab("Symmetries"):
            self._build_symmetry_tab(gui)
        with tabs.add_tab("Preview"):
            self._build_preview_tab(gui)
        with tabs.add_tab("Quality"):
            self._build_quality_tab(gui)
        with tabs.add_tab("Evaluation"):
            self._build_evaluation_tab(gui)
        with tabs.add_tab("File"):
            self._build_file_tab(gui)

    def _build_keypoints_tab(self, gui) -> None:
        self.gui_selected = gui.add_dropdown("Selected", (NONE,), initial_value=NONE)
        self.gui_selected.on_update(self._user_update(self._select_by_name))
        self.gui_name = gui.add_text("Name", "")
        gui.add_button("Rename").on_click(self._action(self._rename))
        gui.add_button("Delete").on_click(self._action(self._delete))
        gui.add_button("Move up").on_click(self._action(lambda: self._reorder(-1)))
        gui.add_button("Move down").on_click(self._action(lambda: self._reorder(+1)))
        self.gui_hidden = gui.add_dropdown("Hidden keypoints", HIDDEN_MODES, initial_value=HIDDEN_MODES[0],
                                           hint="Keypoints behind the surface from your view are dimmed; their "
                                                "labels hidden (no collisions with the visible ones) or greyed")
        self.gui_hidden.on_update(self._user_update(lambda _v: self.sync(force=True)))
        self.gui_see_through = gui.add_checkbox("See-through mesh", False,
                                                hint="Draw the object semi-transparent: most edges join keypoints on "
                                                     "different faces and run inside it (off by default: slow "
                                                     "where the browser renders without a GPU)")
        self.gui_see_through.on_update(self._user_update(lambda _v: self._show_mesh()))
        self.gui_table = gui.add_markdown("")
        with gui.add_folder("Farthest-point sampling"):
            self.gui_fps_k = gui.add_number("Count", 8, min=1, max=64, step=1)
            self.gui_fps_seed = gui.add_number("Seed", 0, min=0, step=1)
            self.gui_fps_centre = gui.add_dropdown("Centre", ("bbox", "mean"), initial_value="bbox",
                                                   hint="Start from the bounding-box centre (PVNet) or the vertex mean")
            gui.add_button("Replace with FPS").on_click(self._confirming(
                self._fps_drops, lambda: self._fps(replace=True), "Replace with FPS"))
            gui.add_button("Fill up with FPS").on_click(self._action(lambda: self._fps(replace=False)))

    def _build_edges_tab(self, gui) -> None:
        gui.add_button("Apply default graph").on_click(self._action(self._default_edges))
        gui.add_markdown("Upper polygon, lower polygon and verticals along the principal axis: 12 edges for "
                         "8 keypoints. Or set the click mode to *pick edge ends* and click two keypoints.")
        self.gui_edge_a = gui.add_dropdown("From", (NONE,), initial_value=NONE)
        self.gui_edge_b = gui.add_dropdown("To", (NONE,), initial_value=NONE)
        for dd in (self.gui_edge_a, self.gui_edge_b):  # the edge they name is drawn highlighted
            dd.on_update(self._user_update(lambda _v: self.sync(force=True)))
        gui.add_button("Add edge").on_click(self._action(lambda: self._edge(add=True)))
        gui.add_button("Remove edge").on_click(self._action(lambda: self._edge(add=False)))
        gui.add_button("Clear edges").on_click(self._confirming(self._clear_drops, self._clear_edges, "Clear edges"))
        self.gui_edges = gui.add_markdown("")

    def _build_symmetry_tab(self, gui) -> None:
        c = self.mesh.centre_mm
        self.gui_sym_axis = gui.add_text("Axis", " ".join(f"{v:.4f}" for v in self.mesh.axis))
        self.gui_sym_offset = gui.add_text("Offset (mm)", " ".join(f"{v:.2f}" for v in c))
        self.gui_sym_n = gui.add_number("n (n-fold)", 2, min=2, max=64, step=1)
        gui.add_button("Add n-fold").on_click(self._action(lambda: self._add_symmetry(discrete=True)))
        gui.add_button("Add continuous").on_click(self._action(lambda: self._add_symmetry(discrete=False)))
        gui.add_button("Suggest from geometry").on_click(self._action(self._suggest))
        self.gui_suggestions = gui.add_markdown("")
        self.gui_accept_one = gui.add_folder("Accept one by one")
        self.gui_accept = gui.add_button("Accept all suggestions", disabled=True)
        self.gui_accept.on_click(self._action(self._accept_suggestions))
        self.gui_sym_remove = gui.add_dropdown("Symmetry", (NONE,), initial_value=NONE)
        gui.add_button("Remove symmetry").on_click(self._action(self._remove_symmetry))
        self.gui_ghosts = gui.add_checkbox("Show ghost copies", True,
                                           hint="The keypoints under every symmetry, drawn as dots")
        self.gui_ghosts.on_update(self._user_update(lambda _v: self.sync(force=True)))
        self.gui_symmetries = gui.add_markdown("")

    def _build_preview_tab(self, gui) -> None:
        p = self._preview_params
        gui.add_button("Render preview").on_click(self._action(lambda: self._preview(rerender=True)))
        gui.add_button("Random view").on_click(self._action(self._random_view))
        self.gui_preview = gui.add_image(np.zeros((8, 8, 3), np.uint8), format="jpeg", jpeg_quality=90)
        self.gui_preview_info = gui.add_markdown("Rendered on the server with the exact K below (viser's own "
                                                 "camera has no principal point).")
        sliders = {name: gui.add_slider(s.label, s.min, s.max, s.step, s.value) for name, s in label_sliders().items()}
        self.gui_sigma, self.gui_paf_width = sliders["sigma_px"], sliders["paf_width_cells"]
        self.gui_drop_occluded = gui.add_checkbox("Drop occluded", False,
                                                  hint="Label as LabelConfig(occluded='drop'): hidden keypoints left out")
        self.gui_show = gui.add_dropdown("Show", SHOW_OPTIONS, initial_value=SHOW_OPTIONS[0])
        for h in (self.gui_sigma, self.gui_paf_width, self.gui_drop_occluded, self.gui_show):
            h.on_update(self._user_update(lambda _v: self._preview(rerender=False)))
        with gui.add_folder("Camera (exact K)", expand_by_default=False):
            self.gui_K = {
                "fx": gui.add_number("fx (px)", p.fx, min=1.0, step=0.001),
                "fy": gui.add_number("fy (px)", p.fy, min=1.0, step=0.001),
                "cx": gui.add_number("cx (px)", p.cx, step=0.001),
                "cy": gui.add_number("cy (px)", p.cy, step=0.001),
                "width": gui.add_number("width (px)", p.width, min=8, step=8),
                "height": gui.add_number("height (px)", p.height, min=8, step=8),
            }
        with gui.add_folder("View", expand_by_default=False):
            self.gui_view = {
                "azimuth_deg": gui.add_slider("azimuth (deg)", -180.0, 180.0, 1.0, p.azimuth_deg),
                "elevation_deg": gui.add_slider("elevation (deg)", -90.0, 90.0, 1.0, p.elevation_deg),
                "roll_deg": gui.add_slider("roll (deg)", -180.0, 180.0, 1.0, p.roll_deg),
                "distance_mm": gui.add_slider("distance (mm)", round(0.6 * self.diameter, 1),
                                              round(20 * self.diameter, 1), 1.0, round(p.distance_mm, 1)),
            }
        self._rng = np.random.default_rng(0)

    def _build_foresight_tab(self, gui) -> None:
        gui.add_markdown("What training will learn, from the shape's symmetries (texture ignored), declared or "
                         "not: an edge a symmetry maps onto itself reversed is drawn both ways in training and "
                         "learnt as zero (dead unless that symmetry is declared); keypoints it swaps are confusable.")
        self.gui_foresight = gui.add_markdown("")
        self.gui_remedies = gui.add_folder("What to do (one click each)")
        self.gui_remedy_text = gui.add_markdown("")

    def _build_evaluation_tab(self, gui) -> None:
        self.gui_eval_colour = gui.add_checkbox("Colour by the evaluation", False,
                                                hint="Keypoints by their median 2D error, edges by their PAF support; "
                                                     "off: the PAF legend's colours")
        self.gui_eval_colour.on_update(self._user_update(lambda _v: self.sync(force=True)))
        self.gui_evaluation = gui.add_markdown("")

    def _build_quality_tab(self, gui) -> None:
        self.gui_views = gui.add_number("Views", 256, min=200, max=5000, step=1)
        gui.add_button("Compute quality report").on_click(self._action(self._quality))
        self.gui_quality = gui.add_markdown("")

    def _build_file_tab(self, gui) -> None:
        doc = self.state.doc
        self.gui_object = gui.add_text("Object name", doc.object_name)
        self.gui_object.on_update(self._user_update(lambda v: self.state.set_object(name=v)))
        self.gui_obj_id = gui.add_number("BOP object id", doc.obj_id or 0, min=0, step=1,
                                         hint="0: not in a BOP dataset (the BOP export needs an id)")
        self.gui_obj_id.on_update(self._user_update(lambda v: self.state.set_object(obj_id=int(v) or None)))
        default = self.keypoints_path or Path.cwd() / f"{doc.object_name}_keypoints.json"
        self.gui_path = gui.add_text("File", str(default))
        gui.add_button("Save").on_click(self._action(self._save))
        gui.add_button("Load").on_click(self._action(self._load))
        gui.add_button("Export BOP + COCO").on_click(self._action(self._export))
        self.gui_eval_path = gui.add_text("Evaluation folder", "",
                                          hint="The --out folder of kppaf eval: results.json (per-keypoint errors) "
                                               "and edges.json (kppaf eval --edges)")
        gui.add_button("Load evaluation").on_click(self._action(
            lambda: self._load_evaluation(Path(self.gui_eval_path.value.strip() or ".").expanduser())))
        self.gui_file = gui.add_markdown(self._file_status())
        self.gui_up = gui.add_dropdown("Display up axis", UP_AXES, initial_value="+z",
                                       hint="Which object axis points up on the screen (display only)")
        self.gui_up.on_update(self._user_update(lambda v: self._set_up_axis(v)))

    def _file_status(self) -> str:
        mesh = self.loaded
        lines = [f"Mesh: {md_escape(mesh.path)} ({len(mesh.mesh.faces):,} faces, file in {mesh.file_units}, "
                 f"diameter {self.diameter:.1f} mm)"]
        if self.autosaver is not None:
            a = self.autosaver
            state = "valid" if not a.last_problems else "incomplete (see the warnings)"
            if a.last_error:
                state = f"FAILED: {md_escape(a.last_error)}"
            lines.append(f"Autosave: every edit goes to {md_escape(a.path)} within {a.delay_s:g} s; "
                         f"last write: {state}")
        else:
            lines.append("Autosave: off (start with `--keypoints FILE` to save every edit)")
        return "  \n".join(lines)

    def _sync_gui(self, snap) -> None:
        doc = snap.doc
        names = doc.names()
        self.gui_undo.disabled = not snap.can_undo
        self.gui_redo.disabled = not snap.can_redo
        options = (NONE, *names)
        sel_name = doc.keypoint(snap.selected).name if snap.selected is not None else NONE
        for dd in (self.gui_selected, self.gui_edge_a, self.gui_edge_b):
            if tuple(dd.options) != options:
                keep = dd.value if dd.value in options else NONE
                dd.options = options
                dd.value = keep
        self.gui_selected.value = sel_name
        if sel_name != NONE and self.gui_name.value != sel_name:
            self.gui_name.value = sel_name
        rows = ["| # | name | x | y | z (mm) |", "|---:|---|---:|---:|---:|"]
        for i, k in enumerate(doc.keypoints):
            mark = "**" if k.uid == snap.selected else ""
            rows.append(f"| {i} | {mark}{md_escape(k.name)}{mark} | {k.xyz[0]:.2f} | {k.xyz[1]:.2f} | {k.xyz[2]:.2f} |")
        self.gui_table.content = "\n".join(rows) if doc.keypoints else "No keypoints yet: click on the object."
        edges = doc.edge_indices()
        self.gui_edges.content = (f"{len(edges)} edges: " + ", ".join(f"{md_escape(names[a])}-{md_escape(names[b])}"
                                                                       for a, b in edges)
                                  if edges else "No edges.")
        sym_labels = [f"{i}: {s.label()}" for i, s in enumerate(doc.symmetries)]
        sym_options = (NONE, *sym_labels)
        if tuple(self.gui_sym_remove.options) != sym_options:
            self.gui_sym_remove.options = sym_options
            self.gui_sym_remove.value = NONE
        self.gui_symmetries.content = ("Symmetries:  \n" + "  \n".join(sym_labels)) if sym_labels else "No symmetries."
        if self.gui_object.value != doc.object_name:
            self.gui_object.value = doc.object_name
        if int(self.gui_obj_id.value) != (doc.obj_id or 0):
            self.gui_obj_id.value = doc.obj_id or 0
        self.gui_problems.content = ("\n".join(f"- {md_escape(p)}" for p in snap.problems)
                                     if snap.problems else f"{len(names)} keypoints, {len(edges)} edges: no problems.")
        self.gui_problems_summary.content = (f"**{len(snap.problems)} warning(s)**, listed under Warnings below" if snap.problems
                                             else f"{len(names)} keypoints, {len(edges)} edges: no problems.")
        self.gui_file.content = self._file_status()

    # -- GUI actions (each returns its status message) -------------------------------------------------

    def _uid_by_name(self, name: str) -> int | None:
        if name == NONE:
            return None
        for k in self.state.doc.keypoints:
            if k.name == name:
                return k.uid
        raise EditError(f"no keypoint named {name!r}")

    def _need_selected(self) -> int:
        uid = self.state.selected
        if uid is None:
            raise EditError("select a keypoint first (click it in the scene, or pick it under Selected)")
        return uid

    def _select_by_name(self, name: str) -> str:
        self.state.select(self._uid_by_name(name))
        return f"selected {name}" if name != NONE else "selection cleared"

    def _rename(self) -> str:
        uid = self._need_selected()
        old = self.state.doc.keypoint(uid).name
        self.state.rename_keypoint(uid, self.gui_name.value)
        return f"renamed {old} to {self.state.doc.keypoint(uid).name}"

    def _delete(self) -> str:
        uid = self._need_selected()
        name = self.state.doc.keypoint(uid).name
        self.state.delete_keypoint(uid)
        return f"deleted {name}"

    def _reorder(self, delta: int) -> str:
        uid = self._need_selected()
        i = self.state.doc.index_of(uid)
        self.state.reorder_keypoint(uid, i + delta)
        return f"{self.state.doc.keypoint(uid).name} is now #{self.state.doc.index_of(uid)}"

    def _fps(self, *, replace: bool) -> str:
        k, seed, centre = int(self.gui_fps_k.value), int(self.gui_fps_seed.value), self.gui_fps_centre.value
        mesh = self.loaded.mesh
        prov = Provenance(method="fps", seed=seed, centre=centre, num_samples=100_000)
        if replace:
            xyz, faces, bary = fps_replace(mesh, k, seed=seed, centre=centre)
            self.state.replace_keypoints(xyz, faces, bary, provenance=prov)
            return f"replaced the set with {k} FPS keypoints (seed {seed}, centre {centre})"
        existing = self.state.doc.xyz()
        xyz, faces, bary = fps_fill(mesh, existing, k, seed=seed, centre=centre)
        if len(xyz) == 0:
            return f"the set already has {len(existing)} >= {k} keypoints: nothing to fill"
        self.state.replace_keypoints(xyz, faces, bary, provenance=prov, keep_existing=True)
        return f"added {len(xyz)} FPS keypoints (now {len(self.state.doc.keypoints)})"

    def _fps_drops(self) -> str | None:
        n = len(self.state.doc.keypoints)
        return None if n == 0 else (f"Replace with FPS drops the {n} keypoint(s) of the set, with the edges and "
                                    "names made for them.")

    def _clear_drops(self) -> str | None:
        n = len(self.state.doc.edges)
        return None if n == 0 else f"Clear edges drops all {n} edge(s) of the graph."

    def _confirming(self, question: Callable[[], str | None], fn: Callable[[], str | None], label: str) -> Callable:
        """A button's callback that first asks, in a dialog, when ``question()`` says what would be lost."""
        def callback(event) -> None:
            q = question()
            if q is None or event.client is None:
                self._action(fn)(event)
                return
            gui = event.client.gui
            with gui.add_modal(f"{label}?") as modal:
                gui.add_markdown(md_escape(q) + " Undo brings it back.")
                go = gui.add_button(label, color="red")
                keep = gui.add_button("Cancel")

                @go.on_click
                def _(e) -> None:
                    modal.close()
                    self._action(fn)(e)

                @keep.on_click
                def _(e) -> None:
                    modal.close()
                    self._say(f"{label}: cancelled, nothing dropped")

        return callback

    def _default_edges(self) -> str:
        n = self.state.apply_default_edges(self.mesh.axis)
        return f"applied the default graph: {n} edges"

    def _edge(self, *, add: bool) -> str:
        a, b = self._uid_by_name(self.gui_edge_a.value), self._uid_by_name(self.gui_edge_b.value)
        if a is None or b is None:
            raise EditError("choose both ends of the edge (From and To)")
        if add:
            self.state.add_edge(a, b)
        else:
            self.state.remove_edge(a, b)
        return f"edge {self.gui_edge_a.value}-{self.gui_edge_b.value} {'added' if add else 'removed'}"

    def _clear_edges(self) -> str:
        self.state.set_edges(())
        return "edges cleared"

    def _add_symmetry(self, *, discrete: bool) -> str:
        axis = _parse_vec(self.gui_sym_axis.value, "axis")
        offset = _parse_vec(self.gui_sym_offset.value, "offset")
        s = discrete_symmetry(axis, int(self.gui_sym_n.value), offset) if discrete else continuous_symmetry(axis, offset)
        self.state.add_symmetry(s)
        return f"added symmetry: {s.label()}"

    def _suggest(self) -> str:
        if not self.analyses.started:
            self.analyses.start()
        if not self.analyses.wait(60.0) or self.analyses.suggestions is None:
            raise EditError(f"the symmetry search did not finish: {self.analyses.progress}")
        self._show_suggestions()
        return f"{len(self._suggestions)} symmetry suggestion(s)"

    def _show_suggestions(self) -> None:
        """The shape's symmetries (searched once, in the background), each with its own Accept button and
        drawn in the view as an axis labelled S1, S2, ..."""
        with self._view_lock:
            self._show_suggestions_locked()

    def _show_suggestions_locked(self) -> None:
        self._suggestions = list(self.analyses.suggestions or [])
        made = [self._suggestion_to_symmetry(s) for s in self._suggestions]
        self.gui_suggestions.content = (
            "Suggested from the geometry (texture NOT considered: keep only what the object really has; the "
            "axes are drawn in the view):  \n"
            + "  \n".join(f"- S{i + 1}: {m.label()} (mean surface distance {s.score_mm:.2f} mm)"
                          for i, (s, m) in enumerate(zip(self._suggestions, made)))
            if made else "No symmetry found in the geometry.")
        self.gui_accept.disabled = not made
        key = tuple(id(s) for s in self._suggestions)
        if key == self._accept_key:
            return
        self._accept_key = key
        for b in self._accept_buttons:
            b.remove()
        self._accept_buttons = []
        with self.gui_accept_one:
            for i in range(len(made)):
                b = self.server.gui.add_button(f"Accept S{i + 1}")
                b.on_click(self._action(lambda i=i: self._accept_one(i)))
                self._accept_buttons.append(b)

    def _accept_one(self, index: int) -> str:
        if not 0 <= index < len(self._suggestions):
            raise EditError(f"no suggestion S{index + 1}")
        s = self._suggestion_to_symmetry(self._suggestions[index])
        self.state.add_symmetry(s)
        return f"accepted S{index + 1}: {s.label()}"

    @staticmethod
    def _suggestion_to_symmetry(s) -> Symmetry:
        if s.kind == "continuous":
            return continuous_symmetry(s.axis, s.offset)
        return discrete_symmetry(s.axis, int(s.n), s.offset)

    def _accept_suggestions(self) -> str:
        if not self._suggestions:
            raise EditError("no suggestions: press 'Suggest from geometry' first")
        made = [self._suggestion_to_symmetry(s) for s in self._suggestions]
        self.state.set_symmetries(made)
        return f"symmetries set to the {len(made)} suggestion(s)"

    def _remove_symmetry(self) -> str:
        v = self.gui_sym_remove.value
        if v == NONE:
            raise EditError("choose the symmetry to remove")
        self.state.remove_symmetry(int(v.split(":", 1)[0]))
        return f"removed symmetry {v}"

    def _read_camera(self) -> CameraParams:
        vals = {k: float(h.value) for k, h in {**self.gui_K, **self.gui_view}.items()}
        vals["width"], vals["height"] = int(vals["width"]), int(vals["height"])
        p = CameraParams(**vals)
        p.check()
        return p

    def _random_view(self) -> str:
        p = random_camera(self._read_camera(), self.diameter, self._rng)
        for k, h in self.gui_view.items():
            h.value = float(np.clip(getattr(p, k), h.min, h.max))
        return self._preview(rerender=True)

    def _preview(self, *, rerender: bool) -> str:
        params = self._read_camera()
        if rerender or self._preview_cache is None or self._preview_cache[0] != params:
            rgb, depth, R, t = render_view(self.mesh.model, params, self.mesh.centre_mm)
            self._preview_cache = (params, rgb, depth, R, t)
        _, rgb, depth, R, t = self._preview_cache
        doc = self.state.doc
        pv = label_preview(rgb, depth, R, t, params.K(), doc.xyz(), np.array(doc.edge_indices()).reshape(-1, 2),
                           sigma_px=float(self.gui_sigma.value), paf_width_cells=float(self.gui_paf_width.value),
                           drop_occluded=bool(self.gui_drop_occluded.value), show=self.gui_show.value)
        self.gui_preview.image = pv.panel
        s = LabelConfig.stride
        x0, y0, x1, y1 = pv.crop
        self.gui_preview_info.content = (
            f"{params.width} x {params.height}, K = [[{params.fx:.1f}, 0, {params.cx:.1f}], [0, {params.fy:.1f}, "
            f"{params.cy:.1f}], [0, 0, 1]]; maps {params.width // s} x {params.height // s} (stride {s}); "
            f"{int(pv.visible.sum())} of {len(pv.visible)} keypoints visible (filled dots; hidden ones as grey "
            f"rings). Shown: pixels {x0}-{x1} x {y0}-{y1}, cropped to the object. PAF colour: direction (hue).")
        self._draw_preview_camera(params, R, t)
        return "preview rendered"

    def _draw_preview_camera(self, params: CameraParams, R: np.ndarray, t: np.ndarray) -> None:
        from viser import transforms as vtf

        T_obj_cam = np.eye(4)
        T_obj_cam[:3, :3] = R.T
        T_obj_cam[:3, 3] = -R.T @ t
        self.server.scene.add_camera_frustum(
            "/object/preview_camera", fov=2 * np.arctan(params.height / 2 / params.fy), aspect=params.width / params.height,
            scale=0.15 * self.diameter, thickness=0.003 * self.diameter, color=(255, 140, 0),
            wxyz=vtf.SO3.from_matrix(T_obj_cam[:3, :3]).wxyz, position=T_obj_cam[:3, 3])

    def _quality(self) -> str:
        doc = self.state.doc
        if len(doc.keypoints) < 2:
            raise EditError("the quality report needs at least 2 keypoints")
        t0 = time.perf_counter()
        n = int(self.gui_views.value)
        self.gui_quality.content = self._quality_text(doc, n)
        return f"quality report over {n} views ({time.perf_counter() - t0:.1f} s)"

    def _quality_text(self, doc, n_views: int) -> str:
        from kppaf_core.objects.quality import quality_report

        rep = quality_report(self.mesh.model, doc.xyz(), n_views=n_views, diameter_mm=self.diameter)
        names = doc.names()
        warn = rep.warnings(names)
        return rep.format([md_escape(n) for n in names]) + (
            "\n\n**Warnings:**  \n" + "  \n".join(f"- {md_escape(w)}" for w in warn) if warn else "\n\nNo warnings.")

    def _path(self) -> Path:
        text = self.gui_path.value.strip()
        if not text:
            raise EditError("give the file to save to (File)")
        return Path(text).expanduser()

    def _write_path(self) -> Path:
        """The File box's path for Save and Export: inside ``write_dir`` (symbolic links followed), else an
        EditError; a relative name is taken relative to ``write_dir``."""
        path = self._path()
        if not path.is_absolute():
            path = self.write_dir / path
        resolved = path.resolve()
        if not resolved.is_relative_to(self.write_dir):
            raise EditError(f"{path}: outside {self.write_dir}, the folder this app writes to; start kppaf author "
                            "with --write-dir to write elsewhere")
        return resolved

    def _save(self) -> str:
        path = self._write_path()
        persist.save_validated(self.state, path, self.loaded, backups=self._backups)
        bak = kps.backup_path(path)
        return f"saved {path}" + (f" (the file as it was before this session is kept as {bak.name})"
                                  if bak.exists() else "")

    def _load(self) -> str:
        path = self._path()
        warnings = self._load_file(path)
        for w in warnings:
            self._say(w)
        return f"loaded {path}" + (f" with {len(warnings)} warning(s)" if warnings else "")

    def _export(self) -> str:
        path = self._write_path()
        written = persist.export_files(self.state, self.loaded, path.parent, path.stem)
        return "wrote " + ", ".join(str(p) for p in written)


def start(mesh: Path | str, *, keypoints: Path | str | None = None, host: str = "127.0.0.1", port: int = 8080,
          units: str = "auto", autosave_delay_s: float = 0.25, write_dir: Path | str | None = None,
          evaluation: Path | str | None = None, display_texture_px: int | None = 2048,
          background: bool = True) -> AuthorApp:
    """Start the authoring app on ``host:port`` (port 0: any free port) and return it; ``app.url`` is its
    address. With ``keypoints`` the set is loaded from that file if it exists and every edit is saved to it.
    Save and Export write under ``write_dir`` only (default: the keypoint file's folder, else the current one).
    ``evaluation``: a ``kppaf eval --out`` folder to show on the mesh. ``display_texture_px``: the largest
    side of the texture the browser is sent (None: as it is). ``background``: load an OBJ's texture and run
    the analyses (shape symmetries, foresight, quality report) after the GUI is up; False: the texture first
    and no analyses until *Suggest from geometry* (the start-up as it was; the benchmark's baseline)."""
    return AuthorApp(mesh, keypoints=keypoints, host=host, port=port, units=units, autosave_delay_s=autosave_delay_s,
                     write_dir=write_dir, evaluation=evaluation, display_texture_px=display_texture_px,
                     background=background)
