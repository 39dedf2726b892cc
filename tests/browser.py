"""Headless Chromium for the replay's tests: a screenshot of a page, or its DOM once its
scripts have run (Debian's chromium; `.ci/run` installs it)."""

import os
import shutil
import subprocess
import tempfile

import pytest

WINDOW = (640, 480)  # pixels


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    if os.environ.get("CI"):
        pytest.fail("chromium is not installed; .ci/run installs the Debian package")
    pytest.skip("chromium is not installed (apt-get install chromium)")


def _run(url: str, budget_ms: int, *action: str) -> subprocess.CompletedProcess:
    # The background-networking flags: this machine's network is closed.
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [chromium(), "--headless", "--no-sandbox", "--disable-gpu",
             "--disable-background-networking", "--disable-component-update",
             "--disable-sync", "--no-first-run", "--disable-quic",
             f"--user-data-dir={profile}", f"--window-size={WINDOW[0]},{WINDOW[1]}",
             f"--virtual-time-budget={budget_ms}", *action, url],
            check=True, capture_output=True, text=True, timeout=120)


def screenshot(url: str, png, budget_ms: int = 1000):
    """The page at ``url`` after ``budget_ms`` of virtual time, as an RGB array (0 to 1)."""
    from matplotlib.image import imread

    _run(url, budget_ms, f"--screenshot={png}")
    return imread(png)[..., :3]


def dom(url: str, budget_ms: int = 1000) -> str:
    """The page's DOM, serialised, after ``budget_ms`` of virtual time."""
    return _run(url, budget_ms, "--dump-dom").stdout
