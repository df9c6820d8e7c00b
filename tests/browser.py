"""A headless Chromium for page tests: Debian's `chromium` driven by Playwright's Python package
(no browser download). Without them a test is skipped, but in CI (CI=true) it fails: `.ci/run`
installs both."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import cv2
import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"


def _unavailable(why: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"{why}: .ci/run must install it")
    pytest.skip(why)


@contextmanager
def browser_page(width: int = 1300, height: int = 1000) -> Iterator[tuple[Any, list[str]]]:
    """A page, and the list its console errors, page errors and dialogs (alert()) go to."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _unavailable("playwright is not installed (pip install -e '.[test]')")
    if shutil.which(CHROMIUM) is None:
        _unavailable(f"{CHROMIUM} not found (apt-get install chromium)")
    problems: list[str] = []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.on("console", lambda m: problems.append(f"console {m.text}")
                    if m.type == "error" else None)
            page.on("pageerror", lambda e: problems.append(f"page error {e}"))

            def dialog(d: Any) -> None:
                problems.append(f"dialog {d.type}: {d.message}")
                d.dismiss()

            page.on("dialog", dialog)
            yield page, problems
        finally:
            browser.close()


def nonblank(png: bytes) -> bool:
    """A screenshot with more than a blank page in it: several colours over a real area."""
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        return False
    background = np.median(image.reshape(-1, 3), axis=0)
    differs = np.abs(image.astype(np.int16) - background).max(axis=2) > 40
    return bool(differs.mean() > 0.05 and image.reshape(-1, 3).std(axis=0).max() > 20)
