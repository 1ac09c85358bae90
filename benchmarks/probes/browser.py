"""Headless Debian chromium driving the viewer page (tests and screenshots), through Playwright.

Convention: the browser is the system's `chromium` (`scripts/setup.sh` installs Debian's package);
Playwright never downloads one. It runs headless with software WebGL (swiftshader, which draws viser's
Gaussian splats), a fresh profile and no background network. viser labels its controls with plain text
beside them, so a control is found as the input in the row whose label reads exactly `label`.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from openhype.core.errors import InputError

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ("--headless=new", "--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--disable-quic")


@contextlib.contextmanager
def chromium_page(url: str, width: int = 1100, height: int = 720, executable: str = CHROMIUM,
                  ready: str | None = "Prompt", timeout_s: float = 30.0) -> Iterator[Any]:
    """A Playwright page of `url` in headless chromium (`width` x `height`), once the text `ready` shows
    (the viewer's GUI has arrived); closed afterwards. `timeout_s` bounds every page action: software
    WebGL takes seconds per frame for 100k Gaussians, and the page answers input between frames."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise InputError("needs playwright: pip install playwright==1.65.2 (the browser is Debian's chromium)") \
            from None
    if not Path(executable).exists():
        raise InputError(f"{executable}: no chromium; install Debian's package (scripts/setup.sh does)")
    profile = tempfile.mkdtemp(prefix="openhype-chromium-")
    try:
        with sync_playwright() as playwright:
            # headless=False: Playwright adds no headless flag of its own; --headless=new is in the args
            context = playwright.chromium.launch_persistent_context(
                profile, executable_path=executable, headless=False, args=list(CHROMIUM_ARGS),
                viewport={"width": width, "height": height})
            try:
                page = context.pages[0] if context.pages else context.new_page()
                page.set_default_timeout(timeout_s * 1000)
                page.goto(url)
                if ready is not None:
                    page.get_by_text(ready, exact=True).wait_for()
                yield page
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def control(page: Any, label: str, kind: str = "input:not([type=hidden])") -> Any:
    """The first `kind` element (a CSS selector: input, [role=slider], ...) in the GUI row labelled `label`."""
    row = page.locator(f"xpath=//label[normalize-space(.)='{label}']/ancestor::div[contains(@class, "
                       "'mantine-Flex-root')][1]")
    return row.locator(kind).first


def type_into(page: Any, label: str, text: str, keystrokes: bool = True) -> None:
    """Replace the text of input `label` by typing it key by key (or, `keystrokes` False, in one input
    event: one update for a page that draws slowly), then Enter."""
    box = control(page, label)
    box.click()
    if keystrokes:
        box.press("Control+a")
        box.press_sequentially(text)
    else:
        box.fill(text)
    box.press("Enter")


def set_slider(page: Any, label: str, value: int) -> None:
    """Move slider `label` to `value` by clicking its track there, as a mouse user would."""
    thumb = control(page, label, "[role=slider]")
    low, high = (float(thumb.get_attribute(name)) for name in ("aria-valuemin", "aria-valuemax"))
    track = control(page, label, ".mantine-Slider-track")
    box = track.bounding_box()
    fraction = (value - low) / (high - low) if high > low else 0.0
    page.mouse.click(box["x"] + fraction * box["width"], box["y"] + box["height"] / 2)
    if thumb.get_attribute("aria-valuenow") != str(value):  # a pixel off: type it into the box beside it
        box_input = control(page, label)
        box_input.click()
        box_input.press("Control+a")
        box_input.press_sequentially(str(value))
        box_input.press("Enter")


def tidy(page: Any) -> None:
    """Close viser's notifications (the software-WebGL warning) and park the mouse where no tooltip shows."""
    for button in page.locator(".mantine-Notification-closeButton").all():
        button.click()
    viewport = page.viewport_size
    page.mouse.move(2, viewport["height"] - 2)


def settled_screenshot(page: Any, tries: int = 20, pause_ms: int = 400) -> np.ndarray:
    """(H, W, 3) uint8 screenshot once two in a row agree (the last colours are drawn), else the last one."""
    previous = None
    for _ in range(tries):
        page.wait_for_timeout(pause_ms)
        shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))
        if previous is not None and np.array_equal(shot, previous):
            break
        previous = shot
    return shot


def wait_until(condition, timeout: float = 30.0, interval: float = 0.1) -> bool:
    """Poll `condition()` until true or `timeout` seconds; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(interval)
    return bool(condition())
