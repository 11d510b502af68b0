"""The inspection page's HTTP API (FastAPI): JSON endpoints with pydantic response models, the frame images
by id, the network maps as small PNGs, and the page's static files.

Nothing is addressed by a path: frames by their id (``SPLIT-SCENE-IMAGE``), objects by obj_id, keypoints
and edges by index; the only files served are the page's own (a fixed list), plotly's bundled
``plotly.min.js``, and frame images the dataset lists, after checking that they resolve to a file under
the dataset root. Every error is JSON: ``{"status": ..., "message": ...}``. Requests whose ``Host`` header
is not in ``allowed_hosts`` are refused (a page on another site cannot reach a local server through DNS
rebinding), and so are requests whose ``Origin`` header names another site (``kppaf_core.hosts`` holds the
rule).
"""

from __future__ import annotations

import functools
import html
import logging
import re
from collections.abc import Sequence
from contextlib import asynccontextmanager
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import anyio
from fastapi import Body, FastAPI, Path as PathParam, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers, MutableHeaders
from starlette.exceptions import HTTPException as StarletteHTTPException

from kppaf_core.hosts import LOOPBACK_HOSTS, host_allowed, origin_allowed
from kppaf_web import schemas as S
from kppaf_core.config import MAX_EDGES, MAX_KEYPOINTS
from kppaf_web.errors import BadRequest, Busy, Forbidden, NotFound, TooLarge, Unavailable
from kppaf_web.frames import FRAME_ID_PATTERN
from kppaf_web.inspector import Inspector

_LOG = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
_STATIC_TYPES = {".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8",
                 ".html": "text/html; charset=utf-8"}

FrameId = Annotated[str, PathParam(pattern=FRAME_ID_PATTERN, max_length=100,
                                   description="A frame id from /api/frames, e.g. test-000001-000005.")]
ObjId = Annotated[int, Query(ge=0, le=2**31 - 1, description="BOP object id.")]
_ERRORS = {400: {"model": S.ErrorResponse}, 403: {"model": S.ErrorResponse}, 404: {"model": S.ErrorResponse},
           409: {"model": S.ErrorResponse}, 413: {"model": S.ErrorResponse}, 422: {"model": S.ErrorResponse}}
_PNG = {200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
              "description": "A PNG image."}}
_IMAGE = {200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}},
                            "image/jpeg": {"schema": {"type": "string", "format": "binary"}}},
                "description": "The frame's image."}}
_JPEG = {200: {"content": {"image/jpeg": {"schema": {"type": "string", "format": "binary"}}},
               "description": "A JPEG image."}}


# The page's files: static/ and its js/ folder (the page's ES modules), names in lower case.
_STATIC_NAME = re.compile(r"^(?:js/)?[a-z0-9_]+\.(?:js|css|html)$")


def static_files_of(folder: Path) -> dict[str, Path]:
    """The files the page may load, by their name under ``/static/``: ``folder``'s own and those of its
    ``js/`` folder, with a name of the served form and a known type; nothing else is served."""
    out = {}
    for path in sorted(folder.rglob("*")):
        name = path.relative_to(folder).as_posix()
        if path.is_file() and not path.is_symlink() and _STATIC_NAME.match(name) and path.suffix in _STATIC_TYPES:
            out[name] = path
    return out


def plotly_js() -> Path:
    """plotly's own bundled ``plotly.min.js`` (the charting library, served locally: no CDN)."""
    path = Path(str(resources.files("plotly") / "package_data" / "plotly.min.js"))
    if not path.is_file():
        raise FileNotFoundError(f"{path}: plotly's bundled plotly.min.js is missing (reinstall plotly)")
    return path


def _json(model: S._Model) -> Response:
    """A response model serialised by pydantic directly: FastAPI would validate it again first, which costs
    more than building it (the schema still comes from each route's ``response_model``)."""
    return Response(model.model_dump_json(), media_type="application/json")


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse(S.ErrorResponse(status=status, message=message).model_dump(), status_code=status)


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors()[:5]:
        loc = ".".join(str(p) for p in err.get("loc", ()) if p not in ("path", "query", "body")) or "request"
        parts.append(f"{loc}: {err.get('msg', 'invalid')}")
    return "invalid request: " + "; ".join(parts)


DECODE_THREADS = 1
"""Worker threads that decode at once. A decode is 5 to 20 ms of mostly pure-Python work holding the GIL: a
thread per waiting request (anyio's default, 40) only takes the GIL from the event loop, which answers every
cached request itself, and from the other decodes."""


class _WholeFileResponse(FileResponse):
    """A ``FileResponse`` (the same headers, ranges and errors) that reads a frame's image in one piece:
    starlette's 64 kB chunks cost a worker thread each (ten for a 640x480 PNG)."""

    chunk_size = 8 << 20


MAX_BODY_BYTES = 64 * 1024
"""The largest request body the server reads (the decode settings are a few hundred bytes): a larger one is
refused with 413 before it is read, so that a huge POST cannot fill the memory."""


class _Guard:
    """ASGI middleware: refuse requests for other ``Host`` names (JSON 400) and from other sites' pages
    (an ``Origin`` that is not this server: JSON 403); add ``nosniff`` and a default ``no-store`` to every
    response."""

    def __init__(self, app, hosts: set[str]) -> None:
        self.app = app
        self.hosts = hosts

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request_headers = Headers(scope=scope)
        host = request_headers.get("host", "")
        if not host_allowed(host, self.hosts):
            msg = f"host {host!r} not allowed: this server answers {sorted(self.hosts)} only"
            await _error(400, msg)(scope, receive, send)
            return
        origin = request_headers.get("origin")
        if not origin_allowed(origin, host, self.hosts):
            msg = f"origin {origin[:200]!r} not allowed: this server answers its own pages only"
            await _error(403, msg)(scope, receive, send)
            return

        length = request_headers.get("content-length")
        if length is not None and (not length.strip().isdigit() or int(length) > MAX_BODY_BYTES):
            await _error(413, f"request body of {length[:20]} bytes: at most {MAX_BODY_BYTES} are accepted")(
                scope, receive, send)
            return
        receive_body = receive
        if length is None and "chunked" in request_headers.get("transfer-encoding", "").lower():
            # No Content-Length: read the body here, up to the limit, then hand it on.
            messages, size = [], 0
            while True:
                message = await receive()
                messages.append(message)
                if message["type"] != "http.request":
                    break
                size += len(message.get("body", b""))
                if size > MAX_BODY_BYTES:
                    await _error(413, f"request body over {MAX_BODY_BYTES} bytes: at most {MAX_BODY_BYTES} "
                                 "are accepted")(scope, receive, send)
                    return
                if not message.get("more_body", False):
                    break
            pending = iter(messages)

            async def receive_body():
                return next(pending, None) or await receive()

        async def send_with_headers(message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                headers["X-Content-Type-Options"] = "nosniff"
                if "cache-control" not in headers:
                    headers["Cache-Control"] = "no-store"
            await send(message)

        await self.app(scope, receive_body, send_with_headers)


def create_app(dataset_root: Path | str | None = None, *, checkpoints: Sequence[Path | str] = (),
               results: Path | str | None = None, inspector: Inspector | None = None,
               allowed_hosts: Sequence[str] = LOOPBACK_HOSTS, precompute: bool = True, **kwargs) -> FastAPI:
    """The inspection app of a dataset with its checkpoints (one or more), a results CSV, or neither.

    ``kwargs`` go to ``Inspector`` (``splits``, ``max_frames``, ``device``, ``title``...); or pass a ready
    ``inspector``. ``precompute``: predict and score every frame in the background while serving.
    ``allowed_hosts``: accepted ``Host`` names (``"*"``: any). Loading errors (a missing dataset, a bad
    checkpoint) raise here, before anything is served.
    """
    if inspector is None:
        if dataset_root is None:
            raise ValueError("give a dataset root or an Inspector")
        inspector = Inspector(dataset_root, checkpoints=checkpoints, results=results, **kwargs)
    insp = inspector
    static_files = static_files_of(STATIC)
    # Every module of the page fetched at once, not level by level as the imports are found.
    preload = "\n".join(f'<link rel="modulepreload" href="/static/{name}">' for name in static_files
                         if name.endswith(".js"))
    index_html = ((STATIC / "index.html").read_text(encoding="utf-8").replace("{{title}}", html.escape(insp.title))
                  .replace("{{modulepreload}}", preload))
    plotly_path = plotly_js()
    hosts = {h.lower() for h in allowed_hosts}

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        if precompute:
            insp.start()
        yield
        insp.stop()

    # No /docs or /redoc: FastAPI's pages load their scripts from a CDN; the schema is at /openapi.json.
    app = FastAPI(title="kppaf inspect", version=str(S.SCHEMA_VERSION), lifespan=lifespan, docs_url=None,
                  redoc_url=None,
                  description="Predictions of keypoints, PAFs and poses on a BOP dataset, frame by frame.")
    app.state.inspector = insp
    # With decode processes a thread only waits on its decode: one per decode the pool admits, and a few
    # more that find it full and answer 503 at once.
    pool = insp.decode_pool
    decode_limiter = anyio.CapacityLimiter(DECODE_THREADS if pool is None else pool.capacity + 8)

    app.add_middleware(_Guard, hosts=hosts)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException):
        msg = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 404 and msg == "Not Found":
            msg = f"no such endpoint: {request.url.path!r}"
        return _error(exc.status_code, msg)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError):
        return _error(422, _validation_message(exc))

    for cls, status in ((NotFound, 404), (Unavailable, 409), (Forbidden, 403), (BadRequest, 400),
                        (TooLarge, 413)):
        def handler(request: Request, exc: Exception, status: int = status):
            return _error(status, str(exc))

        app.add_exception_handler(cls, handler)

    @app.exception_handler(Busy)
    async def busy(request: Request, exc: Busy):
        response = _error(503, str(exc))
        response.headers["Retry-After"] = "1"
        return response

    @app.exception_handler(Exception)
    async def server_error(request: Request, exc: Exception):
        _LOG.exception("%s %s failed", request.method, request.url.path)
        # The details (with the server's paths) go to the server's log, not to the page.
        return _error(500, f"internal error ({type(exc).__name__}); the server's log has the details")

    # -- the page ------------------------------------------------------------------------------------------

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def index() -> HTMLResponse:
        return HTMLResponse(index_html)

    @app.get("/static/{name:path}", include_in_schema=False)
    def static(name: Annotated[str, PathParam(pattern=_STATIC_NAME.pattern, max_length=80)]):
        path = static_files.get(name)  # a fixed list: the request's name never reaches the file system
        if path is None:
            raise NotFound(f"no static file {name!r}")
        return FileResponse(path, media_type=_STATIC_TYPES[path.suffix], headers={"Cache-Control": "no-cache"})

    @app.get("/vendor/plotly.min.js", include_in_schema=False)
    def plotly() -> FileResponse:
        return FileResponse(plotly_path, media_type=_STATIC_TYPES[".js"],
                            headers={"Cache-Control": "public, max-age=86400"})

    # -- the API -------------------------------------------------------------------------------------------

    @app.get("/api/info", response_model=S.Info, responses=_ERRORS)
    def info() -> Response:
        """The dataset, its objects, the decoder settings and the sliders of the decode debugger."""
        return _json(insp.info())

    @app.get("/api/frames", response_model=S.FrameList, responses=_ERRORS)
    def frames(obj_id: Annotated[int | None, Query(ge=0, le=2**31 - 1, description="Only frames showing it.")] = None,
               sort: Annotated[Literal["id", "error"], Query(description="error: failures first.")] = "id",
               offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
               limit: Annotated[int, Query(ge=1, le=5000)] = 1000) -> Response:
        """The frames, filtered by object and sorted by id or by error (failing frames first)."""
        return _json(insp.frame_list(obj_id=obj_id, sort=sort, offset=offset, limit=limit))

    @app.get("/api/frames/{frame_id}", response_model=S.FrameSummary, responses=_ERRORS)
    def frame(frame_id: FrameId) -> Response:
        return _json(insp.summary_of(insp.ref(frame_id)))

    @app.get("/api/frames/{frame_id}/image", response_class=Response, responses={**_IMAGE, **_ERRORS})
    def image(frame_id: FrameId) -> Response:
        """The frame's image as the dataset holds it (PNG or JPEG; other formats re-encoded as PNG)."""
        path, data, media = insp.image(frame_id)
        headers = {"Cache-Control": "private, max-age=3600"}
        if path is not None:
            return _WholeFileResponse(path, media_type=media, headers=headers)
        return Response(data, media_type=media, headers=headers)

    @app.get("/api/frames/{frame_id}/thumbnail", response_class=Response, responses={**_JPEG, **_ERRORS})
    def thumbnail(frame_id: FrameId) -> Response:
        return Response(insp.thumbnail(frame_id), media_type="image/jpeg",
                        headers={"Cache-Control": "private, max-age=3600"})

    @app.get("/api/frames/{frame_id}/overlay", response_model=S.Overlay, responses=_ERRORS)
    async def overlay(frame_id: FrameId) -> Response:
        """Everything the page draws on a frame, with the checkpoints' decoder settings: ground truth,
        predicted instances with their skeletons, poses and metrics, peaks, map geometry, timings."""
        data = insp.cached("overlay", frame_id)
        if data is None:
            data = await run_in_threadpool(insp.overlay_json, frame_id)
        return Response(data, media_type="application/json")

    @app.post("/api/frames/{frame_id}/decode", response_model=S.Prediction, responses=_ERRORS)
    async def decode(frame_id: FrameId, request: Annotated[S.DecodeRequest, Body()]) -> Response:
        """Grouping and PnP re-run on the frame's cached network output with the given settings, per model
        (``models[i]`` for ``Info.models[i]``; the others keep their stored settings)."""
        return _json(await anyio.to_thread.run_sync(functools.partial(insp.decode, frame_id, request),
                                                    limiter=decode_limiter))

    @app.get("/api/frames/{frame_id}/heatmap", response_class=Response, responses={**_PNG, **_ERRORS})
    async def heatmap(frame_id: FrameId, obj_id: ObjId,
                      keypoint: Annotated[int | None, Query(ge=0, le=MAX_KEYPOINTS - 1,
                                                            description="Omitted: the maximum over "
                                                            "the object's keypoints.")] = None) -> Response:
        """A heatmap as an 8-bit grey PNG at map resolution (value x 255); place it with the overlay's
        ``maps[].A_img_map``."""
        data = insp.cached("heatmap", frame_id, obj_id, keypoint)
        if data is None:
            data = await run_in_threadpool(insp.heatmap_png, frame_id, obj_id, keypoint)
        return Response(data, media_type="image/png")

    @app.get("/api/frames/{frame_id}/paf", response_class=Response, responses={**_PNG, **_ERRORS})
    async def paf(frame_id: FrameId, obj_id: ObjId,
                  edge: Annotated[int | None, Query(ge=0, le=MAX_EDGES - 1, description="Omitted: per cell the edge "
                                                    "of the largest magnitude.")] = None) -> Response:
        """A PAF as an RGB PNG at map resolution: R = 128 + 127 vx, G = 128 + 127 vy, B = 255 |v|."""
        data = insp.cached("paf", frame_id, obj_id, edge)
        if data is None:
            data = await run_in_threadpool(insp.paf_png, frame_id, obj_id, edge)
        return Response(data, media_type="image/png")

    @app.get("/api/summary", response_model=S.Summary, responses=_ERRORS)
    def summary() -> Response:
        """The per-object AuC table in the paper's format and the accuracy-threshold curves."""
        return _json(insp.summary())

    @app.get("/api/summary/frames", response_model=S.SummaryFrames, responses=_ERRORS)
    def summary_frames(obj_id: ObjId,
                       metric: Annotated[str, Query(max_length=40, description="A metric's name or column "
                                                    "(Info.thresholds, the table's headers).")],
                       max_error: Annotated[float | None, Query(ge=0, allow_inf_nan=False, description="A curve "
                                                                "point's threshold: the instances counted there."
                                                                )] = None) -> Response:
        """The instances behind a cell of the summary's table (all of an object's, worst first) or a point of
        a curve (those with an error up to its threshold)."""
        return _json(insp.summary_frames(obj_id, metric, max_error))

    return app
