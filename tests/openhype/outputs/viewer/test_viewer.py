"""`openhype view` in a real browser: Debian's chromium, headless, driven by Playwright.

Each test starts the viewer on a free local port on the tiny run, opens the page, works its GUI with the
keyboard and the mouse as a user would, and reads back both what the server holds (its GUI handles and
the Gaussian colours it sent) and what the browser drew (screenshots).
"""

import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from benchmarks.probes.browser import (
    chromium_page,
    control,
    set_slider,
    settled_screenshot,
    type_into,
    wait_until,
)
from openhype.cli import main
from openhype.core.config_loader import load_config
from openhype.core.run_store import RunStore
from openhype.outputs.viewer.app import TYPING_PAUSE_S, load_viewer
from openhype.outputs.viewer.splats import coloured, scaled
from openhype.query.gaussians import gaussian_relevancies
from tests.conftest import smoke_overrides

ROOT = Path(__file__).resolve().parents[4]
MAP_WIDTH = 40  # the current view's map: small, so the background decoding stays short in tests
VIEWPORT = (900, 600)  # software WebGL draws every pixel on the CPU


@pytest.fixture(scope="module")
def splat_run(tiny_run, tmp_path_factory) -> Path:
    """A copy of the tiny run whose auto-encoder trained 100 epochs (3 s) and whose splat trained 10 steps, at
    the default settings. On the shared run's 5-epoch auto-encoder every Gaussian's geodesic decodes nearly
    alike at every step (its lifted features: colours at steps 2 and 18 differ by more than 8/255 on 0.1% of
    the Gaussians), so the Granularity slider would have nothing to show; with 100 epochs they differ on
    99.8% (lifted) and 99.6% (learned features)."""
    run = tmp_path_factory.mktemp("viewer") / "run"
    shutil.copytree(tiny_run, run, ignore=shutil.ignore_patterns(".lock"))
    assert main(["train-ae", str(run), "--epochs", "100", "--force", "--quiet"]) == 0
    assert main(["train", str(run), "--field", "splat", "--steps", "10", "--force", "--quiet",
                 *smoke_overrides("splat")]) == 0
    return run


@pytest.fixture(scope="module")
def segmented_run(splat_run, tmp_path_factory) -> Path:
    """A copy of `splat_run` with `openhype segment`'s tree (RUN/segments/)."""
    run = tmp_path_factory.mktemp("segmented") / "run"
    shutil.copytree(splat_run, run, ignore=shutil.ignore_patterns(".lock"))
    assert main(["segment", str(run), "--field", "splat"]) == 0
    return run


@pytest.fixture
def viewer(splat_run):
    lines = []
    viewer = load_viewer(RunStore(splat_run), load_config(), "splat", host="127.0.0.1", port=0, map_width=MAP_WIDTH,
                         log=lines.append)
    viewer.lines = lines
    yield viewer
    viewer.stop()


def _scored_prompts(viewer, since: int) -> list[str]:
    """The prompts the viewer recoloured the Gaussians for, from its log lines after line `since`."""
    return [line.split("'")[1] for line in viewer.lines[since:] if line.startswith("view: '")]


def _canvas_shot(page) -> np.ndarray:
    """(h, w, 3) int16: the drawn scene below the toast and left of the GUI panel."""
    shot = settled_screenshot(page)
    return shot[160:, : int(shot.shape[1] * 0.6)].astype(np.int16)


def _sent_colours(viewer) -> np.ndarray:
    return np.array(viewer.splats.rgbs, copy=True)


@pytest.mark.browser
def test_typing_a_prompt_and_moving_granularity_recolour_the_gaussians(viewer):
    rgb = _sent_colours(viewer)
    np.testing.assert_allclose(rgb / 255.0, viewer.colourer.rgbs, atol=1 / 255 + 1e-6)  # no prompt yet: RGB
    with chromium_page(viewer.url, *VIEWPORT) as page:
        assert wait_until(lambda: len(viewer.server.get_clients()) == 1)
        type_into(page, "Prompt", "red chair")
        assert wait_until(lambda: viewer.prompt.value == "red chair")
        assert viewer.wait_idle(30)
        prompted = _sent_colours(viewer)
        relevancy = gaussian_relevancies(viewer.engine, viewer.colourer.scorer.gaussians, ["red chair"])[0].numpy()
        np.testing.assert_allclose(prompted / 255.0, coloured(viewer.colourer.rgbs, relevancy, "both"),
                                   atol=1 / 255 + 1e-6)
        # "both" paints the Gaussians in the upper half of the relevancy range: those changed, the rest did not
        upper = scaled(relevancy) > 0.75
        changed = np.abs(prompted.astype(int) - rgb).max(axis=1) > 2
        assert upper.any() and changed[upper].mean() > 0.9 and not changed[scaled(relevancy) < 0.5].any()
        assert "red chair" in viewer.status.content

        control(page, "Aggregate").click()
        assert wait_until(lambda: viewer.aggregate.value is False)
        shots, colours = {}, {}
        for step in (2, 18):
            set_slider(page, "Granularity", step)
            assert wait_until(lambda step=step: viewer.granularity.value == step), viewer.granularity.value
            assert viewer.wait_idle(30)
            colours[step] = _sent_colours(viewer)
            shots[step] = _canvas_shot(page)
            relevancy = gaussian_relevancies(viewer.engine, viewer.colourer.scorer.gaussians, ["red chair"], step)
            expected = coloured(viewer.colourer.rgbs, relevancy[0].numpy(), "both")
            assert np.abs(colours[step] / 255.0 - expected).max() <= 1 / 255 + 1e-6
        assert not np.array_equal(colours[2], colours[18])
        changed = np.abs(shots[2] - shots[18]).max(axis=2) > 8
        assert changed.mean() > 0.02, f"only {changed.mean():.2%} of the scene's pixels changed"
    seconds = [s for kind, s, _ in viewer.timings if kind == "colours"]
    assert seconds and max(seconds) < 1.0, seconds
    assert any("recoloured" in line for line in viewer.lines)


@pytest.mark.browser
def test_the_first_minute_camera_slider_keys_granularity_note_and_typing(viewer, splat_run):
    start = RunStore(splat_run).scene().split("test")[0].camera.camera_to_world.double().numpy()
    with chromium_page(viewer.url, *VIEWPORT) as page:
        assert wait_until(lambda: len(viewer.server.get_clients()) == 1)
        client = next(iter(viewer.server.get_clients().values()))
        # the browser starts at test camera 0's pose, looking along its axis
        assert wait_until(lambda: np.allclose(client.camera.position, start[:3, 3], atol=1e-3))
        look = np.asarray(client.camera.look_at) - np.asarray(client.camera.position)
        assert np.dot(look / np.linalg.norm(look), start[:3, 2]) > 0.999

        # Granularity is grey while Aggregate is ticked, and the page says how to enable it
        assert viewer.granularity.disabled and viewer.granularity_note.visible
        page.get_by_text("untick", exact=False).wait_for()
        control(page, "Aggregate").click()
        assert wait_until(lambda: viewer.aggregate.value is False and not viewer.granularity_note.visible)
        page.get_by_text("untick", exact=False).wait_for(state="detached")

        # arrow keys on the focused slider move the slider, not the camera
        before = np.array(client.camera.position, copy=True)
        thumb = control(page, "Granularity", "[role=slider]")
        thumb.focus()
        for _ in range(2):
            thumb.press("ArrowRight")
        assert wait_until(lambda: viewer.granularity.value == 3), viewer.granularity.value
        time.sleep(1.0)  # a held arrow would fly the camera every frame meanwhile
        assert np.allclose(client.camera.position, before, atol=1e-6), (client.camera.position, before)

        # a prompt typed key by key is scored once, when typing pauses: a shorter prompt only where the
        # server saw typing pause after it (a browser busy drawing can hold a keystroke back that long)
        assert viewer.wait_idle(30)
        arrivals: list[tuple[float, str]] = []
        viewer.prompt.on_update(lambda _event: arrivals.append((time.monotonic(), str(viewer.prompt.value))))
        done = len(viewer.lines)
        box = control(page, "Prompt")
        box.click()
        box.press_sequentially("legs", delay=60)
        assert wait_until(lambda: viewer.prompt.value == "legs")
        time.sleep(1.0)
        assert viewer.wait_idle(30)
        scored = _scored_prompts(viewer, done)
        gaps = [(prompt, later - at) for (at, prompt), (later, _) in zip(arrivals, arrivals[1:])]
        paused = {prompt for prompt, gap in gaps if gap > TYPING_PAUSE_S - 0.05}
        assert scored.count("legs") == 1 and scored[-1] == "legs", (scored, gaps)
        assert set(scored[:-1]) <= paused, (scored, gaps)
        assert "legs" in viewer.status.content, viewer.status.content
        # Enter scores at once, without the pause
        box.press("End")
        box.press_sequentially(" of the table", delay=60)
        box.press("Enter")
        assert wait_until(lambda: "legs of the table" in viewer.status.content, timeout=10), viewer.status.content
        assert viewer.wait_idle(30)
        assert viewer.typing_waits[-1] < TYPING_PAUSE_S / 4, viewer.typing_waits  # it did not wait for a pause
        assert max(viewer.typing_waits) >= TYPING_PAUSE_S  # the typed prompt did


def test_keystrokes_are_scored_once_typing_pauses_and_a_resent_prompt_not_again(viewer):
    """The typing pause on the server alone, keystrokes 60 ms apart as a typist sends them (in a browser a
    page busy drawing the colours of each keystroke would space them out)."""
    assert viewer.wait_idle(30)
    done = len(viewer.lines)
    for typed in ("l", "le", "leg", "legs"):
        viewer.prompt.value = typed
        viewer.refresh(typed=True)
        time.sleep(0.06)
    assert viewer.wait_idle(30)
    assert _scored_prompts(viewer, done) == ["legs"], viewer.lines[done:]
    viewer.refresh(typed=True)  # the same prompt again
    assert viewer.wait_idle(30)
    assert _scored_prompts(viewer, done) == ["legs"], viewer.lines[done:]
    viewer.prompt.value = "table"
    viewer.refresh()  # the Query button: at once
    assert viewer.wait_idle(30)
    assert _scored_prompts(viewer, done) == ["legs", "table"], viewer.lines[done:]
    assert viewer.typing_waits[-1] < TYPING_PAUSE_S / 4, viewer.typing_waits  # the button did not wait for a pause


@pytest.mark.browser
def test_clicking_a_point_lists_its_hierarchy_and_show_switches_the_colours(viewer):
    steps = load_config().query.steps
    with chromium_page(viewer.url, *VIEWPORT) as page:
        assert wait_until(lambda: len(viewer.server.get_clients()) == 1)
        type_into(page, "Prompt", "table")
        # viser sends every GUI change through one 50 ms slot that keeps the newest: a control changed
        # within 50 ms of the last keystroke would drop it, so the test waits for the prompt to arrive
        assert wait_until(lambda: viewer.prompt.value == "table")
        box = control(page, "Show")
        box.click()
        page.get_by_role("option", name="relevancy", exact=True).click()
        assert wait_until(lambda: viewer.show.value == "relevancy")
        assert viewer.wait_idle(30)
        relevancy = gaussian_relevancies(viewer.engine, viewer.colourer.scorer.gaussians, ["table"])[0].numpy()
        expected = coloured(viewer.colourer.rgbs, relevancy, "relevancy")
        assert np.abs(_sent_colours(viewer) / 255.0 - expected).max() <= 1 / 255 + 1e-6

        viewport = page.viewport_size
        page.mouse.click(viewport["width"] * 0.3, viewport["height"] * 0.55)
        assert wait_until(lambda: viewer.last_hierarchy is not None, timeout=30)
        hierarchy = viewer.last_hierarchy
        assert [s.step for s in hierarchy] == list(range(1, steps + 1))
        assert [s.radius for s in hierarchy] == sorted((s.radius for s in hierarchy), reverse=True)
        assert "step 1 = finest" in viewer.hierarchy.content and hierarchy[0].top[0][0] in viewer.hierarchy.content
        page.get_by_text("step 1 = finest").wait_for(timeout=30_000)  # the browser shows it too
        assert viewer.wait_idle(60)
        assert any(kind == "map" for kind, _, _ in viewer.timings)  # the current view's map was made
        assert viewer.view_image.image.shape[1] == MAP_WIDTH


@pytest.mark.browser
def test_the_nerf_viewer_renders_the_browser_camera_on_the_server(tiny_run):
    viewer = load_viewer(RunStore(tiny_run), load_config(), "nerf", host="127.0.0.1", port=0, map_width=MAP_WIDTH,
                         log=lambda line: None)
    try:
        assert viewer.splats is None
        with chromium_page(viewer.url, *VIEWPORT) as page:
            type_into(page, "Prompt", "red chair")
            assert wait_until(lambda: any(kind == "map" for kind, _, _ in viewer.timings), timeout=45)
            assert viewer.wait_idle(45)
            shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))
            assert shot[200:, :500].std() > 5  # the background image arrived: not a blank canvas
    finally:
        viewer.stop()


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.slow
def test_the_view_command_prints_its_url_serves_the_page_and_stops_on_ctrl_c(run_copy):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen([sys.executable, "-m", "openhype.cli", "view", str(run_copy), "--port", "0",
                                "--field", "splat"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               env=env, cwd=ROOT)
    try:
        url, deadline = None, time.monotonic() + 50
        printed = []
        while url is None and time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            printed.append(line)
            if line.startswith("view: ") and " at http://" in line:
                url = line.split(" at ")[1].split()[0]
        assert url, "".join(printed)
        assert any("a prompt change costs" in line for line in printed)
        with urllib.request.urlopen(url, timeout=10) as response:
            assert response.status == 200 and b"<html" in response.read().lower()
        process.send_signal(signal.SIGINT)
        rest, _ = process.communicate(timeout=20)
        assert process.returncode == 0, rest
        assert "view: stopped" in rest
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_bad_view_input_exits_2_with_one_line(tiny_run, run_copy, tmp_path, capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["view", str(tiny_run), "--port", str(port)]) == 2
        err = capsys.readouterr().err
        assert "in use" in err and str(port) in err and len(err.strip().splitlines()) == 1
    shutil.rmtree(run_copy / "field" / "nerf")
    cases = [(["view", str(run_copy), "--field", "nerf", "--port", str(_free_port())], "no trained field"),
             (["view", str(tmp_path / "missing"), "--port", str(_free_port())], "no such run directory"),
             (["view", str(tiny_run), "--port", "70000"], "not a port number"),
             (["view", str(tiny_run), "--map-width", "4"], "--map-width"),
             (["view", str(tiny_run), "--max-splats", "0"], "--max-splats")]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.browser
def test_the_segments_mode_colours_by_segment_and_a_click_names_one(segmented_run):
    from openhype.outputs.pictures import segment_colours

    lines = []
    viewer = load_viewer(RunStore(segmented_run), load_config(), "splat", host="127.0.0.1", port=0,
                         map_width=MAP_WIDTH, log=lines.append)
    try:
        assert viewer.segments is not None and any("segments" in line for line in lines)
        with chromium_page(viewer.url, *VIEWPORT) as page:
            assert wait_until(lambda: len(viewer.server.get_clients()) == 1)
            control(page, "Segments").click()
            page.get_by_role("option", name="level 1", exact=True).click()
            assert wait_until(lambda: viewer.segment_mode.value == "level 1")
            assert viewer.wait_idle(30)
            expected = segment_colours(viewer.segments.levels[1])
            assert np.abs(_sent_colours(viewer) / 255.0 - expected).max() <= 1 / 255 + 1e-6
            assert "Segments of level 1" in viewer.status.content
            viewport = page.viewport_size
            # clicks across the view until one lands on a segmented Gaussian (a click on the room or on a
            # Gaussian no segment holds names none); then its node's best phrase is shown, in the browser too
            segment = -1
            for x, y in ((0.3, 0.55), (0.5, 0.5), (0.4, 0.6), (0.6, 0.6), (0.5, 0.7), (0.7, 0.5), (0.2, 0.7)):
                viewer.last_segment = None
                page.mouse.click(viewport["width"] * x, viewport["height"] * y)
                assert wait_until(lambda: viewer.last_segment is not None, timeout=30)
                level, segment = viewer.last_segment
                assert level == 1 and "level 1" in viewer.hierarchy.content
                if segment >= 0:
                    break
            assert segment >= 0, "no click of seven across the view landed on a segment"
            label = viewer.segments.nodes[(1, segment)]["labels"][0][0]
            assert label in viewer.hierarchy.content
            page.get_by_text(f"Segment {segment} of level 1", exact=False).wait_for(timeout=30_000)
    finally:
        viewer.stop()


def test_a_budget_sends_the_browser_the_most_visible_gaussians_and_scores_them_all(splat_run):
    import torch

    lines = []
    viewer = load_viewer(RunStore(splat_run), load_config(), "splat", host="127.0.0.1", port=0, map_width=MAP_WIDTH,
                         log=lines.append, max_splats=200)
    try:
        total = len(viewer.colourer.rgbs)
        assert total > 200 and len(viewer.shown) == 200 and (np.diff(viewer.shown) > 0).all()
        field = viewer.field.to_gaussians()
        visible = torch.sigmoid(field.opacity_logits) * torch.exp(field.log_scales.double().mean(-1))
        np.testing.assert_array_equal(viewer.shown, np.sort(torch.topk(visible, 200).indices.numpy()))
        assert any(f"sent 200 of {total:,} Gaussians" in line for line in lines)
        viewer.prompt.value = "table"
        viewer.refresh()
        assert viewer.wait_idle(30)
        relevancy = gaussian_relevancies(viewer.engine, viewer.colourer.scorer.gaussians, ["table"])[0].numpy()
        assert len(relevancy) == total  # every Gaussian scored; the browser gets the colours of those it has
        expected = coloured(viewer.colourer.rgbs, relevancy, viewer.show.value)[viewer.shown]
        np.testing.assert_allclose(_sent_colours(viewer) / 255.0, expected, atol=1 / 255 + 1e-6)  # viser sends uint8
    finally:
        viewer.stop()
