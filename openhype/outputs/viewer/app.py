"""The viser server of `openhype view`: the scene, its cameras, the query GUI and the hierarchy on click.

Convention: one `Viewer` serves one trained field of a run. A splat field's Gaussians are sent once
(`splats.splat_arrays`, the scene's own world frame, "up" from its cameras) and recoloured on every
selection change; a NeRF field is rendered on the server for the browser camera (`render_width` wide)
and sent as the background image. The GUI labels are exactly: `Prompt` (text), `Granularity` (slider,
geodesic step 1 = finest at the boundary .. T = coarsest near the origin), `Aggregate` (checkbox: the
softmax aggregate over all steps instead of one step), `Show` (RGB | relevancy | both), `Phrases` (more
phrases for the hierarchy, comma-separated), `Cameras` (the frustums on or off); while Aggregate is ticked,
Granularity is greyed out and a note under it says how to enable it. A typed prompt is scored once typing
pauses (`TYPING_PAUSE_S`), not at every keystroke, and not again when the browser resends it. The browser
starts at the first test camera's pose.
Where `openhype segment` wrote RUN/segments/ for this field, `Segments` (off | level 0 | level 1 ...)
colours the Gaussians by segment, and a click names the segment under it (its tree node's labels).
A splat of more than `max_splats` Gaussians sends the browser only that many, the most visible (opacity x size,
`splats.shown_subset`); every Gaussian is scored, and the hierarchy and maps read them all.
The map of the current view (`map_width` wide, the camera of the client that moved last) and the
hierarchy of a clicked pixel are computed by a background worker, so the GUI stays responsive;
Gaussian recolouring has its own worker. `timings` records every update: ("colours", seconds from the
GUI change to the colours being sent, seconds of scoring) and ("map", seconds, seconds of rendering and
decoding).
"""

from __future__ import annotations

import dataclasses
import html
import math
import socket
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from openhype.core.errors import InputError
from openhype.outputs.pictures import to_uint8
from openhype.outputs.viewer.cameras import browser_camera, look_at_point, pixel_at, pose_of, up_direction, vertical_fov
from openhype.outputs.viewer.scoring import (
    BrowserRender,
    GaussianColourer,
    PromptEncoder,
    Selection,
    render_view,
    view_relevancy,
)
from openhype.outputs.viewer.splats import SHOW_MODES, SplatArrays, coloured, shown_subset, splat_arrays, subset
from openhype.outputs.viewer.worker import LatestWorker
from openhype.outputs.walks import markdown, scene_phrases, split_phrases, walk
from openhype.query.composited import GaussianScorer, takes_gaussian_path

if TYPE_CHECKING:
    from openhype.core.config import Config
    from openhype.core.run_store import RunStore
    from openhype.outputs.segment_run import LoadedSegments
    from openhype.query.engine import QueryEngine
    from openhype.query.gaussians import DecodedGaussians
    from representations.base import SceneField

SETTLE_S = 0.25  # a camera is rendered once it has been still this long (dragging sends many poses)
# Gaussians sent to the browser at most (the most visible; every Gaussian is still scored): a laptop's browser
# sorts and draws about a million at interactive rates
MAX_SPLATS = 1_000_000
TYPING_PAUSE_S = 0.4  # a typed prompt is scored once typing has paused this long (every keystroke sends it)
# viser 1.1.1 flies the camera on arrow keys unless the focused element is an input, textarea or select (its
# isFormElement); a slider's thumb is none of those, so the keys moved both. This page script, run once from
# a 1-pixel image's onload (viser's HTML control sets innerHTML, where <script> does not run), stops a key
# pressed on a slider at <body>: after React's root has moved the slider, before viser's document listener.
# Enter in a text field clicks the Query button, so a prompt is scored without waiting for the typing pause;
# 120 ms later, as viser throttles every GUI message through one 50 ms slot that keeps only the newest (a
# click at once would drop the last keystroke's update).
PAGE_SCRIPT = (
    "if(!window.openhypeKeys){window.openhypeKeys=true;"
    "document.body.addEventListener('keydown',function(e){var t=e.target;if(!t||!t.closest)return;"
    "if(t.closest('[role=slider]')){e.stopPropagation();return;}"
    "if(e.key==='Enter'&&t.tagName==='INPUT'&&t.type==='text'){"
    "var b=Array.from(document.querySelectorAll('button')).find(function(x){return x.textContent.trim()==='Query';});"
    "if(b)setTimeout(function(){b.click();},120);}});}"
)
PIXEL = "data:image/gif;base64,R0lGODlhAQABAIAAAAAAAP///yH5BAEAAAAALAAAAAABAAEAAAIBRAA7"
GRANULARITY_NOTE = "*Granularity picks one geodesic step: untick **Aggregate** to use it.*"


@dataclasses.dataclass(frozen=True)
class BrowserCamera:
    """A client's camera when it last moved."""

    client_id: int
    wxyz: tuple[float, ...]
    position: tuple[float, ...]
    fov: float
    aspect: float

    def camera(self, width: int):
        return browser_camera(np.array(self.wxyz), np.array(self.position), self.fov, self.aspect, width)


@dataclasses.dataclass(frozen=True)
class Job:
    selection: Selection
    view: BrowserCamera | None
    submitted: float
    screen: tuple[float, float] | None = None  # a click
    typed: bool = False  # a keystroke in Prompt: run once typing pauses


def check_port(host: str, port: int) -> None:
    """`InputError` unless `host:port` can be listened on now (port 0: any free port)."""
    if not 0 <= port <= 65535:
        raise InputError(f"--port {port}: not a port number (0..65535; 0 picks a free one)")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds: TIME_WAIT is free
        try:
            probe.bind((host, port))
        except OSError as error:
            what = "in use" if port else "not available"
            raise InputError(f"--port {port}: cannot listen on {host}:{port} ({what}: {error.strerror or error})") \
                from None


class Viewer:
    """A running viewer (start it with `start_viewer`). Its GUI handles are attributes for tests:
    prompt, granularity, aggregate, show, phrases, status, view_image, hierarchy; `splats` is the Gaussian
    handle of a splat field (None for a NeRF), `colourer` its `GaussianColourer`. `splat` is a splat field's
    arrays and decoded Gaussians (None for a NeRF)."""

    def __init__(self, store: RunStore, kind: str, field: SceneField, engine: QueryEngine, *,
                 splat: tuple[SplatArrays, DecodedGaussians] | None, host: str, port: int, prompt: str = "",
                 map_width: int = 128, render_width: int = 192, log: Callable[[str], None] = print,
                 segments: LoadedSegments | None = None, max_splats: int = MAX_SPLATS):
        import viser

        self.store, self.kind, self.field, self.engine, self.log = store, kind, field, engine, log
        self.segments = segments if splat is not None else None  # `openhype segment`'s tree, if written
        # the Gaussians' relevancies, scored once per selection for their colours and, on the Gaussian path
        # (query.path=gaussians: `scorer`, None on the pixel path), for the current view's map, composited
        self.gaussian_scorer = GaussianScorer(engine, field, splat[1]) if splat is not None else None
        on_gaussians = splat is not None and takes_gaussian_path(engine.config, field, kind)
        self.scorer = self.gaussian_scorer if on_gaussians else None
        self.scene = store.scene()
        self.map_width, self.render_width = map_width, render_width
        self.max_splats = max_splats
        self.shown: np.ndarray | None = None  # the Gaussians sent to the browser (None: all); all are scored
        self.steps = engine.config.steps
        self.encoder = PromptEncoder(engine)
        self.timings: list[tuple[str, float, float]] = []
        self.typing_waits: list[float] = []  # per recolour, the seconds it waited for typing to pause (0: none)
        self._submitted_at = -math.inf  # when Query was last clicked (Enter in Prompt clicks it), time.monotonic()
        self._coloured_for: Selection | None = None  # the selection the Gaussians' colours show now
        self.last_hierarchy: list | None = None
        self.last_segment: tuple[int, int] | None = None
        self._view: BrowserCamera | None = None
        self._rendered: tuple[BrowserCamera, BrowserRender] | None = None
        self._nerf_rgb: tuple[BrowserCamera, np.ndarray] | None = None
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        if port and self.server.get_port() != port:  # viser moves on to the next free port; we do not
            self.server.stop()
            raise InputError(f"--port {port}: {host}:{port} is in use")
        self.url = f"http://{_url_host(host)}:{self.server.get_port()}"
        try:
            self._add_scene(splat)
            self.update_costs = self._measure_updates() if self.colourer is not None else {}
            self._add_gui(prompt)
        except BaseException:
            self.server.stop()
            raise
        self._colour_worker = LatestWorker("viewer-colours", {"colours": self._update_colours}, self._failed)
        self._view_worker = LatestWorker("viewer-view", {"click": self._update_hierarchy, "map": self._update_map},
                                         self._failed)
        self.server.on_client_connect(self._connected)
        self.server.scene.on_click()(self._clicked)
        self.refresh()

    # -- the scene -------------------------------------------------------------------------------
    def _add_scene(self, splat: tuple[SplatArrays, DecodedGaussians] | None) -> None:
        frames = self.scene.frames
        init = self.scene.scene_init()
        self.colourer: GaussianColourer | None = None
        self.splats = None
        if splat is not None:
            arrays = splat[0]
            self.colourer = GaussianColourer(self.encoder, self.gaussian_scorer, arrays.rgbs,
                                           self.segments.levels if self.segments is not None else None)
            self.shown = shown_subset(arrays, self.max_splats)
            sent = subset(arrays, self.shown)
            if self.shown is not None:
                self.log(f"view: the browser is sent {len(sent):,} of {len(arrays):,} Gaussians, the most visible "
                         "(opacity x size; --max-splats N), all of them scored")
            self.splats = self.server.scene.add_gaussian_splats(
                "/gaussians", centers=sent.centers, covariances=sent.covariances, rgbs=sent.rgbs,
                opacities=sent.opacities)
            centre = np.median(arrays.centers, axis=0)
        elif self.scene.points is not None and len(self.scene.points):
            centre = np.median(self.scene.points, axis=0)
        else:
            centre = ((init.bounds_min + init.bounds_max) / 2).numpy()
        up = up_direction([frame.camera for frame in frames])
        self.server.scene.set_up_direction(tuple(float(v) for v in up))
        scale = 0.02 * init.scene_scale
        self.frustums = []
        for frame in frames:
            wxyz, position = pose_of(frame.camera)
            self.frustums.append(self.server.scene.add_camera_frustum(
                f"/cameras/{frame.split}/{frame.name}", fov=vertical_fov(frame.camera),
                aspect=frame.camera.width / frame.camera.height, scale=scale, thickness=0.04 * scale,
                color=(230, 120, 20) if frame.split == "test" else (90, 90, 90), wxyz=wxyz, position=position))
        # the browser starts at the first test camera's pose: where the fields were trained to be seen from
        # (a step behind it sits among floaters), looking along its axis at the scene's depth, its own up
        start = (self.scene.split("test") or frames)[0].camera
        initial = self.server.initial_camera
        initial.position = tuple(float(v) for v in start.camera_to_world[:3, 3].double().numpy())
        initial.look_at = tuple(float(v) for v in look_at_point(start, centre))
        initial.up = tuple(float(v) for v in -start.camera_to_world[:3, 1].double().numpy())
        initial.fov = vertical_fov(start)
        self._marker_radius = 0.01 * init.scene_scale

    def _measure_updates(self) -> dict[str, float]:
        """Seconds of a prompt change (a new prompt, aggregate) and of a Granularity change (one step) on
        these Gaussians, scoring and colours, measured once at start-up and logged."""
        labels = scene_phrases(self.scene) or ["object", "chair"]
        self.encoder.prepare(labels[0])  # loads the text model: not part of a change
        fresh = next((p for p in ("a chair", "the table", "a lamp") if p not in labels), labels[-1])
        costs = {}
        for name, selection in (("prompt", Selection(fresh, None, "both")),
                                ("granularity", Selection(fresh, max(1, self.steps // 2), "both"))):
            started = time.perf_counter()
            self.colourer.colours(selection)
            costs[name] = time.perf_counter() - started
        self.log(f"view: on {len(self.colourer.rgbs)} Gaussians a prompt change costs {costs['prompt']:.3f} s "
                 f"(new prompt, aggregate) and a Granularity change {costs['granularity']:.3f} s (one step), "
                 "scoring and colours")
        return costs

    # -- the GUI ---------------------------------------------------------------------------------
    def _add_gui(self, prompt: str) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", show_share_button=False)  # sharing opens a tunnel
        self.prompt = gui.add_text("Prompt", initial_value=prompt, hint="a text query, e.g. legs of the red chair")
        self.query_now = gui.add_button("Query", hint="score the prompt now (or press Enter in Prompt)")
        self.granularity = gui.add_slider("Granularity", min=1, max=self.steps, step=1, initial_value=1,
                                          hint=f"geodesic step: 1 = finest (boundary) .. {self.steps} = coarsest")
        self.aggregate = gui.add_checkbox("Aggregate", initial_value=True,
                                          hint="the softmax aggregate over every step instead of one step")
        self.granularity_note = gui.add_markdown(GRANULARITY_NOTE)  # says why the slider is grey
        self.show = gui.add_dropdown("Show", options=SHOW_MODES, initial_value="both")
        self.phrases = gui.add_text("Phrases", initial_value="", hint="more phrases for the hierarchy, comma-separated")
        self.segment_mode = None
        if self.segments is not None:
            options = ("off", *(f"level {level}" for level in range(len(self.segments.levels))))
            self.segment_mode = gui.add_dropdown("Segments", options=options, initial_value="off",
                                                 hint="colour the Gaussians by `openhype segment`'s tree (level 0 = "
                                                      "objects); click a segment to name it")
        self.cameras = gui.add_checkbox("Cameras", initial_value=True,
                                        hint="the train (grey) and test (orange) cameras")
        self.granularity.disabled = True
        self.status = gui.add_markdown("Type a prompt.")
        self.view_image = gui.add_image(np.full((72, self.map_width, 3), 255, np.uint8), label="Current view",
                                        format="png")
        self.hierarchy = gui.add_markdown("*Click a point of the scene to list its hierarchy, fine to coarse.*")

        def changed(event: Any) -> None:
            if event.target is self.aggregate:  # a GUI property set re-renders the panel: only on a change
                self.granularity.disabled = self.aggregate.value
                self.granularity_note.visible = self.aggregate.value
            # a keystroke's update that reaches the server just after Enter's click (a busy browser or its
            # message throttle can hold it back longer than the click's delay) belongs to the submitted prompt:
            # it is scored at once too, not after a typing pause
            submitted = time.monotonic() - self._submitted_at < 5 * TYPING_PAUSE_S
            self.refresh(typed=event.target is self.prompt and not submitted)

        def submit(_event: Any) -> None:
            self._submitted_at = time.monotonic()
            self.refresh()  # a job that does not wait replaces the typed one

        for handle in (self.prompt, self.granularity, self.aggregate, self.show, self.segment_mode):
            if handle is not None:
                handle.on_update(changed)
        self.query_now.on_click(submit)
        gui.add_html(f'<img alt="" width="1" height="1" src="{PIXEL}" onload="{html.escape(PAGE_SCRIPT)}">')

        @self.cameras.on_update
        def _(_event: Any) -> None:
            for frustum in self.frustums:
                frustum.visible = self.cameras.value

    def selection(self) -> Selection:
        step = None if self.aggregate.value else int(self.granularity.value)
        mode = "off" if self.segment_mode is None else str(self.segment_mode.value)
        return Selection(str(self.prompt.value).strip(), step, str(self.show.value),
                         None if mode == "off" else int(mode.split()[-1]))

    def refresh(self, typed: bool = False) -> None:
        """Recompute what the GUI shows for the current selection (in the background); `typed`: the prompt
        changed by a keystroke, so the workers wait for typing to pause first."""
        job = Job(self.selection(), self._view, time.perf_counter(), typed=typed)
        if self.colourer is not None:
            self._colour_worker.submit("colours", job)
        if job.view is not None:
            self._view_worker.submit("map", job)

    # -- clients and their cameras ---------------------------------------------------------------
    def _connected(self, client: Any) -> None:
        def moved(camera: Any) -> None:
            self._view = BrowserCamera(client.client_id, tuple(float(v) for v in camera.wxyz),
                                       tuple(float(v) for v in camera.position), float(camera.fov),
                                       float(camera.aspect))
            self._view_worker.submit("map", Job(self.selection(), self._view, time.perf_counter()))

        client.camera.on_update(moved)

    def _clicked(self, event: Any) -> None:
        camera = event.client.camera
        view = BrowserCamera(event.client.client_id, tuple(float(v) for v in camera.wxyz),
                             tuple(float(v) for v in camera.position), float(camera.fov), float(camera.aspect))
        self._view_worker.submit("click", Job(self.selection(), view, time.perf_counter(),
                                              tuple(float(v) for v in event.screen_pos)))

    # -- the workers' jobs -----------------------------------------------------------------------
    def _update_colours(self, job: Job) -> None:
        started = time.perf_counter()
        if job.typed and not self._colour_worker.settled("colours", TYPING_PAUSE_S):
            return  # another keystroke came: its job scores the longer prompt
        waited = time.perf_counter() - started
        if job.typed and job.selection == self._coloured_for:
            return  # the browser resent the prompt shown already (a repeated message, a key that left it alike)
        colouring = self.colourer.colours(job.selection)
        self.splats.rgbs = colouring.colours if self.shown is None else colouring.colours[self.shown]
        self._coloured_for = job.selection
        seconds = time.perf_counter() - job.submitted
        self.timings.append(("colours", seconds, colouring.relevancy_s))
        self.typing_waits.append(waited)
        selection = job.selection
        if selection.segments is not None:
            count = int(self.segments.levels[selection.segments].max(initial=-1)) + 1  # ids are 0 .. K-1
            self.status.content = (f"Segments of level {selection.segments}: {count} (grey: none); click one to "
                                   "name it.")
            return
        if colouring.relevancy is None:
            self.status.content = "Type a prompt." if not selection.prompt else "Showing RGB."
            return
        what = selection.describe(self.steps)
        self.status.content = (f"**{selection.prompt}** ({what}): relevancy {colouring.relevancy.min():.3f}.."
                               f"{colouring.relevancy.max():.3f} on {len(colouring.colours)} Gaussians, "
                               f"updated in {seconds:.2f} s")
        self.log(f"view: '{selection.prompt}' ({what}) recoloured {len(colouring.colours)} Gaussians in "
                 f"{seconds:.3f} s (scoring {colouring.relevancy_s:.3f} s, colours {colouring.colour_s:.3f} s)")

    def _rendered_view(self, view: BrowserCamera, wait: bool) -> BrowserRender | None:
        """The decoded render of `view` (cached per camera); None when the camera moved on while waiting."""
        if self._rendered is not None and self._rendered[0] == view:
            return self._rendered[1]
        if wait and not self._view_worker.settled("map", SETTLE_S):
            return None
        rendered = render_view(self.field, self.engine, view.camera(self.map_width), decode=self.scorer is None)
        self._rendered = (view, rendered)
        return rendered

    def _update_map(self, job: Job) -> None:
        if job.typed and not self._view_worker.settled("map", TYPING_PAUSE_S):
            return
        started = time.perf_counter()
        view, selection = job.view, job.selection
        fresh = self._rendered is None or self._rendered[0] != view
        if self.colourer is None and (self._nerf_rgb is None or self._nerf_rgb[0] != view):
            if not self._view_worker.settled("map", SETTLE_S):
                return
            with torch.no_grad():  # a NeRF: its RGB at the larger width first, it is quick
                rgb = self.field.render(view.camera(self.render_width)).rgb.clamp(0, 1).cpu().numpy()
            self._nerf_rgb = (view, rgb)
            self._background(view, rgb)
        rendered = self._rendered_view(view, wait=fresh and self.colourer is not None)
        if rendered is None:
            return
        relevancy = None if selection.show == "RGB" else view_relevancy(self.encoder, rendered, selection,
                                                                        self.scorer)
        self.view_image.image = to_uint8(coloured(rendered.rgb, relevancy, selection.show))
        seconds = time.perf_counter() - started
        if self.colourer is None:
            rgb = self._nerf_rgb[1]
            large = None if relevancy is None else _resized(relevancy, rgb.shape[:2])
            self._background(view, coloured(rgb, large, selection.show))
            if relevancy is not None:
                self.status.content = (f"**{selection.prompt}** ({selection.describe(self.steps)}): relevancy "
                                       f"{relevancy.min():.3f}..{relevancy.max():.3f} on the current view, "
                                       f"updated in {time.perf_counter() - job.submitted:.2f} s")
        self.timings.append(("map", seconds, rendered.render_s + rendered.decode_s if fresh else 0.0))
        where = f"map of the current view ({rendered.camera.width}x{rendered.camera.height})"
        self.log(f"view: {where} in {seconds:.2f} s (render {rendered.render_s:.2f} s, decode "
                 f"{rendered.decode_s:.2f} s)" if fresh else f"view: {where} rescored in {seconds:.3f} s")

    def _background(self, view: BrowserCamera, picture: np.ndarray) -> None:
        client = self.server.get_clients().get(view.client_id)
        if client is not None:
            client.scene.set_background_image(to_uint8(picture), format="jpeg")

    def _update_hierarchy(self, job: Job) -> None:
        view, selection = job.view, job.selection
        if self._rendered is not None and self._rendered[0] == view:
            camera, tangent_map, depth_map = (self._rendered[1].camera, self._rendered[1].tangent,
                                              self._rendered[1].depth)
            column, row = pixel_at(camera, job.screen)
            tangent, depth = tangent_map[row, column], float(depth_map[row, column])
        else:
            camera = view.camera(self.map_width)
            column, row = pixel_at(camera, job.screen)
            with torch.no_grad():
                out = self.field.render(camera, pixels=torch.tensor([row * camera.width + column]))
            tangent, depth = out.feature[0].cpu(), float(out.depth[0])
        if selection.segments is not None:
            self._name_segment(camera, column, row, selection.segments)
            return
        extra = [selection.prompt, *split_phrases(str(self.phrases.value))]
        phrases = scene_phrases(self.scene, [p for p in extra if p])
        if not phrases:
            self.hierarchy.content = "*Type a prompt (or phrases) to name the levels of a clicked point.*"
            return
        self.encoder.prepare(*phrases)  # embedded here, under the lock, not inside walk
        steps = walk(self.engine, tangent, phrases)
        self.last_hierarchy = steps
        title = f"Pixel ({column}, {row}) of the view at {camera.width}x{camera.height}, step 1 = finest"
        self.hierarchy.content = markdown(steps, title, top=2)
        if depth > 0:
            self.server.scene.add_icosphere("/picked", radius=self._marker_radius, color=(255, 0, 200),
                                            position=tuple(float(v) for v in camera.points_at_depth(
                                                torch.tensor([depth]), torch.tensor([row * camera.width + column]))[0]))
        self.log(f"view: hierarchy of pixel ({column}, {row}) in {time.perf_counter() - job.submitted:.2f} s: "
                 f"{steps[0].top[0][0]} .. {steps[-1].top[0][0]}")

    @torch.no_grad()
    def _name_segment(self, camera: Any, column: int, row: int, level: int) -> None:
        """Name the segment of `level` that covers pixel (column, row) most: its tree node's labels."""
        segments = torch.from_numpy(self.segments.levels[level])
        count = int(segments.max()) + 1
        onehot = torch.zeros(len(segments), count + 1)
        onehot[torch.arange(len(segments)), torch.where(segments < 0, count, segments)] = 1.0
        weights, _ = self.field.composite_values(camera, onehot.to(self.engine.device))
        segment = int(weights[row, column, :count].argmax()) if float(weights[row, column, :count].sum()) > 0 else -1
        self.last_segment = (level, segment)
        if segment < 0:
            self.hierarchy.content = f"*No segment of level {level} at pixel ({column}, {row}).*"
            return
        node = self.segments.nodes[(level, segment)]
        labels = "; ".join(f"{name} {score:.2f}" for name, score in node.get("labels", [])) or "(no phrase)"
        parent = self.segments.nodes.get((level - 1, int(self.segments.levels[level - 1][node["gaussians"][0]])))
        above = f"; inside **{parent['labels'][0][0]}**" if parent and parent.get("labels") else ""
        self.hierarchy.content = (f"**Segment {segment} of level {level}** ({len(node['gaussians'])} Gaussians"
                                  f"{above}): {labels}")
        self.log(f"view: segment {segment} of level {level} at pixel ({column}, {row}): {labels}")

    def _failed(self, kind: str, error: BaseException) -> None:
        message = str(error) if isinstance(error, InputError) else f"{type(error).__name__}: {error}"
        self.status.content = f"**{kind} failed:** {message}"
        self.log(f"view: {kind} failed: {message}")

    # -- control ---------------------------------------------------------------------------------
    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Whether both workers finished everything asked of them within `timeout` seconds."""
        deadline = time.monotonic() + timeout
        return (self._colour_worker.wait_idle(timeout)
                and self._view_worker.wait_idle(max(0.0, deadline - time.monotonic())))

    def stop(self) -> None:
        self._colour_worker.stop()
        self._view_worker.stop()
        self.server.stop()


def _url_host(host: str) -> str:
    if host in ("", "0.0.0.0", "::"):
        return "localhost"
    return f"[{host}]" if ":" in host else host


def _resized(relevancy: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) map -> bilinear (height, width)."""
    tensor = torch.as_tensor(np.ascontiguousarray(relevancy), dtype=torch.float32)[None, None]
    return torch.nn.functional.interpolate(tensor, size=size, mode="bilinear", align_corners=False)[0, 0].numpy()


def load_viewer(store: RunStore, config: Config, kind: str, *, host: str, port: int, prompt: str = "",
                map_width: int = 128, log: Callable[[str], None] = print, max_splats: int = MAX_SPLATS) -> Viewer:
    """Load field KIND of a run (decoding a splat's Gaussians once) and start its viewer."""
    try:
        import viser  # noqa: F401
    except ImportError:
        raise InputError("openhype view needs viser: pip install viser==1.1.1") from None
    from openhype.query.engine import engine_for, renders_language
    from openhype.query.gaussians import cached_decoded_gaussians
    from openhype.stages.lifting import gaussian_features
    from representations.base import has_gaussians

    check_port(host, port)
    if renders_language(store, kind):
        raise InputError(f"the {kind} field renders encoder features (train.target=clip); the viewer walks "
                         "hyperbolic geodesics: view a field trained on tangent targets")
    engine = engine_for(store, config.query)
    field = store.load_field(kind, engine.device)
    splat = None
    if has_gaussians(field):
        features = gaussian_features(field, config.query.gaussian_features, str(store.field_dir(kind)))
        arrays = splat_arrays(field.to_gaussians(features))
        gaussians = cached_decoded_gaussians(store, kind, field, engine)
        made = "loaded the decoded geodesics from the run's cache" if gaussians.cached else "decoded the geodesics"
        log(f"view: {made} of {len(arrays)} Gaussians in {gaussians.seconds:.1f} s")
        splat = (arrays, gaussians)
    segments = None
    if splat is not None:
        from openhype.outputs.segment_run import load_segments

        segments = load_segments(store.segments_dir, len(splat[0]), store.current_field_stamp(kind).digest)
        if segments is not None:
            log(f"view: the segments of {segments.path} (the Segments control)")
    return Viewer(store, kind, field, engine, splat=splat, host=host, port=port, prompt=prompt,
                  map_width=map_width, log=log, segments=segments, max_splats=max_splats)
