"""A real browser for tests: Debian's Chromium, headless, driven by Playwright (never a browser it downloads).

`open_pages(urls, wants)` opens each URL in a page of one fresh browser and counts, per page, the bytes it receives
from each host:port (Chrome DevTools' Network events), until every page has what it wants or the time is up.
Run as a script (`python headless_browser.py '{"urls": [...], "wants": [...]}'`, e.g. inside a network namespace), it
prints those counts as JSON.
"""

from __future__ import annotations

import importlib.util
import json
import re
import sys
import tempfile
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"  # Debian's package (.ci/run installs it)
# no connections of the browser's own (the machine's network is closed), a fresh profile each launch
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
FETCH_S = 120.0  # until a page has what it wants (a 43 MB Wasm viewer, compiled on a busy 2-core machine)


def missing() -> str | None:
    """Why there is no browser to drive here, or None."""
    if not Path(CHROMIUM).is_file():
        return f"no {CHROMIUM} (Debian's chromium package; .ci/run installs it)"
    if importlib.util.find_spec("playwright") is None:
        return "playwright is not installed (the test extra)"
    return None


class _Counter:
    """Bytes a page receives, by host:port of the request."""

    def __init__(self, context, page):
        self.received: dict[str, int] = {}
        self._urls: dict[str, str] = {}
        cdp = context.new_cdp_session(page)
        cdp.send("Network.enable")
        cdp.on("Network.requestWillBeSent", lambda e: self._urls.__setitem__(e["requestId"], e["request"]["url"]))
        cdp.on("Network.dataReceived", self._count)

    def _count(self, event) -> None:
        m = re.match(r"https?://([^/]+)/", self._urls.get(event["requestId"], ""))
        if m:
            self.received[m.group(1)] = self.received.get(m.group(1), 0) + event["dataLength"]


def open_pages(
    urls: list[str], wants: list[tuple[str, int]], timeout: float = FETCH_S, screenshot: str | None = None
) -> list[dict[str, int]]:
    """Per URL, the bytes received by host:port once page i has wants[i] = (host:port, bytes), or at the timeout.
    `screenshot`: a PNG of the first page, taken then."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        context = pw.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, args=FLAGS, headless=True, viewport={"width": 1280, "height": 800}
        )
        try:
            pages = [context.new_page() for _ in urls]
            counters = [_Counter(context, p) for p in pages]
            for page, url in zip(pages, urls, strict=True):
                page.goto(url, wait_until="commit")
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and any(
                c.received.get(where, 0) < need for c, (where, need) in zip(counters, wants, strict=True)
            ):
                pages[0].wait_for_timeout(250)  # lets Playwright deliver the pages' events
            if screenshot:
                pages[0].wait_for_timeout(3000)  # the views drawn
                pages[0].screenshot(path=screenshot)
            return [dict(c.received) for c in counters]
        finally:
            context.close()


if __name__ == "__main__":
    args = json.loads(sys.argv[1])
    print(json.dumps(open_pages(args["urls"], [tuple(w) for w in args["wants"]], args.get("timeout", FETCH_S))))
