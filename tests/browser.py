"""Open an HTML page in headless Chromium, offline, and read what the browser made of it.

No Python dependency: the browser is driven through its own command line. ``--dump-dom`` prints
the document after its scripts ran (``--virtual-time-budget`` lets timers and animation frames
run for that many virtual milliseconds first), ``--screenshot`` writes a PNG of the window, and
``--enable-logging=stderr`` prints every console message (uncaught errors included) to standard
error, which is read here as a second witness beside the page's own ``#errors``.

Nothing can be fetched: every request to the network goes to a proxy this module listens with on
the loopback interface, which records the request and closes the connection without answering.
A self-contained page makes none; :attr:`Page.requests` lists any that were tried.

Set ``MAGALIGN_CHROMIUM`` to a browser's executable to use one not on the ``PATH``.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import tempfile
import threading
from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path
from types import TracebackType

import numpy as np

NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
"""Executables tried in turn on the ``PATH`` (Debian's package installs ``chromium``)."""

HOW_TO_GET_ONE = (
    "no headless browser: install Debian's chromium (apt-get install chromium) "
    "or set MAGALIGN_CHROMIUM to a Chromium executable"
)

BUDGET_MS = 5000
"""Virtual time the page's scripts get before the DOM is read or the picture taken, ms."""

TIMEOUT_S = 120.0
"""Wall-clock limit of one browser run, s (a run takes about a second on two cores)."""

WINDOW = (1280, 2000)
"""Window of a screenshot, CSS pixels: wide as a laptop screen, tall enough for the page's top."""

COLOURED = 0.2
"""Least difference between a pixel's largest and smallest channel (0 to 1) to call it coloured."""

# Flags that keep a throwaway browser quiet and offline: no sandbox (CI runs as root), no GPU, no
# first-run, sync, component or background fetches, and every request through the dead proxy.
_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-default-apps",
    "--metrics-recording-only",
    "--hide-scrollbars",
    "--force-device-scale-factor=1",
    "--no-pings",
    "--disable-domain-reliability",
    "--disable-client-side-phishing-detection",
    "--disable-breakpad",
    "--disable-features=NetworkTimeServiceQuerying,OptimizationHints,MediaRouter,Translate",
    # Without this, loopback addresses bypass the proxy; with it, they go to it too.
    "--proxy-bypass-list=<-loopback>",
)

BROWSER_SERVICES = re.compile(
    r"^[A-Z]+ (http://)?([\w.-]+\.)?(google\.com|gstatic\.com|googleapis\.com)[:/]"
)
"""Requests the browser makes for itself on any page, an empty one too (sign-in, time and update
checks to Google's hosts, which no flag of Chromium 150 or 156 turns all off): not the page's."""

# A console line of Chromium's log: [pid:tid:date:LEVEL:CONSOLE(line)] "message", source: url (n)
_CONSOLE = re.compile(r":CONSOLE[:(]\d*\)?\]\s*\"(?P<message>.*)\", source: (?P<source>.*)$")


def find_chromium() -> str | None:
    """The browser's executable: ``MAGALIGN_CHROMIUM`` if set, else the first of NAMES found."""
    chosen = os.environ.get("MAGALIGN_CHROMIUM")
    if chosen:
        return shutil.which(chosen)
    for name in NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


class DeadProxy:
    """An HTTP proxy on the loopback interface that answers nothing and records each request.

    Used as a context manager; :attr:`requests` holds the first line of every request that
    reached it (``CONNECT host:443 HTTP/1.1`` for HTTPS, ``GET http://... HTTP/1.1`` for HTTP).
    """

    def __init__(self) -> None:
        self.requests: list[str] = []
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.bind(("127.0.0.1", 0))
        self._server.listen(16)
        self._server.settimeout(0.2)
        self.port: int = self._server.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def __enter__(self) -> DeadProxy:
        self._thread.start()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        self._stop.set()
        self._thread.join()
        self._server.close()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                connection, _ = self._server.accept()
            except TimeoutError:
                continue
            with connection:
                connection.settimeout(1.0)
                try:
                    head = connection.recv(4096)
                except OSError:
                    head = b""
                line = head.split(b"\r\n", 1)[0].decode("latin-1")
                if not BROWSER_SERVICES.match(line):
                    self.requests.append(line or "(a connection that sent nothing)")


@dataclass
class Page:
    """What the browser made of a page: its DOM after scripts ran, and what it tried or said."""

    dom: str
    """The serialised document after the scripts ran (``--dump-dom``)."""
    console: list[str] = field(default_factory=list)
    """Every console message, ``message (source)``."""
    requests: list[str] = field(default_factory=list)
    """The first line of every network request the page tried (all refused), the browser's own
    (BROWSER_SERVICES) left out."""

    @property
    def console_errors(self) -> list[str]:
        """Console messages of uncaught exceptions and promise rejections."""
        return [line for line in self.console if "Uncaught" in line]

    def element(self, ident: str) -> Element | None:
        """The element with this ``id``, or None."""
        return find(self.dom, ident)


@dataclass
class Element:
    """One element of a serialised DOM: its tag, attributes, text and the tags inside it."""

    tag: str
    attributes: dict[str, str]
    text: str
    inner_tags: list[str]


class _Finder(HTMLParser):
    """Collects the element with one id: its attributes, its text and the tags nested in it."""

    # Elements that never hold others (no end tag), so they open no level of nesting.
    _VOID = frozenset(
        [
            "area",
            "base",
            "br",
            "col",
            "embed",
            "hr",
            "img",
            "input",
            "link",
            "meta",
            "param",
            "source",
            "track",
            "wbr",
        ]
    )

    def __init__(self, ident: str) -> None:
        super().__init__(convert_charrefs=True)
        self.ident = ident
        self.found: Element | None = None
        self._depth = 0

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        attributes = {name: value or "" for name, value in attrs}
        if self._depth:
            assert self.found is not None
            self.found.inner_tags.append(tag)
            if tag not in self._VOID:
                self._depth += 1
        elif self.found is None and attributes.get("id") == self.ident:
            self.found = Element(tag, attributes, "", [])
            self._depth = 0 if tag in self._VOID else 1

    def handle_startendtag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if self._depth:
            assert self.found is not None
            self.found.inner_tags.append(tag)
        elif self.found is None and dict(attrs).get("id") == self.ident:
            self.found = Element(tag, {name: value or "" for name, value in attrs}, "", [])

    def handle_endtag(self, tag: str) -> None:
        if self._depth:
            self._depth -= 1

    def handle_data(self, data: str) -> None:
        if self._depth:
            assert self.found is not None
            self.found.text += data


def find(dom: str, ident: str) -> Element | None:
    """The element of ``dom`` (serialised HTML) whose ``id`` is ``ident``, or None."""
    finder = _Finder(ident)
    finder.feed(dom)
    finder.close()
    return finder.found


def body_attributes(dom: str) -> dict[str, str]:
    """The attributes of the document's ``<body>`` (``data-ready`` among them)."""
    match = re.search(r"<body\b([^>]*)>", dom, flags=re.IGNORECASE)
    if match is None:
        return {}
    return {
        name.lower(): value
        for name, value in re.findall(r'([\w:-]+)\s*=\s*"([^"]*)"', match.group(1))
    }


def external_references(dom: str) -> list[str]:
    """Every ``src`` or ``href`` that points outside the file (not ``data:``, ``#``, or empty)."""
    found = re.findall(r'\b(?:src|href)\s*=\s*"([^"]*)"', dom, flags=re.IGNORECASE)
    return [ref for ref in found if ref and not ref.startswith(("data:", "#", "javascript:"))]


def _run(browser: str, page: Path, extra: list[str], proxy: DeadProxy) -> tuple[str, list[str]]:
    with tempfile.TemporaryDirectory(prefix="magalign-browser-") as profile:
        command = [
            browser,
            *_FLAGS,
            f"--user-data-dir={profile}",
            f"--proxy-server=127.0.0.1:{proxy.port}",
            "--enable-logging=stderr",
            "--v=0",
            f"--virtual-time-budget={BUDGET_MS}",
            *extra,
            page.resolve().as_uri(),
        ]
        done = subprocess.run(
            command,
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
            check=False,
            env={**os.environ, "HOME": profile},
        )
    if done.returncode != 0:
        tail = "\n".join(done.stderr.splitlines()[-20:])
        raise RuntimeError(f"{browser} exited with {done.returncode} on {page}:\n{tail}")
    console = []
    for line in done.stderr.splitlines():
        match = _CONSOLE.search(line)
        if match:
            console.append(f"{match['message']} ({match['source']})")
    return done.stdout, console


def load(page: Path, browser: str) -> Page:
    """The page as the browser leaves it after BUDGET_MS of virtual time, offline.

    Parameters
    ----------
    page : Path
        An HTML file; it is opened as a ``file://`` URL.
    browser : str
        The Chromium executable (:func:`find_chromium`).
    """
    with DeadProxy() as proxy:
        dom, console = _run(browser, page, ["--dump-dom"], proxy)
    return Page(dom, console, list(proxy.requests))


def screenshot(page: Path, browser: str, out: Path, window: tuple[int, int] = WINDOW) -> list[str]:
    """Write a PNG of the page's window to ``out``; the network requests it tried (none, if
    self-contained).

    Parameters
    ----------
    page : Path
        An HTML file.
    browser : str
        The Chromium executable.
    out : Path
        Where the PNG goes, ``window`` pixels (width, height).
    """
    with DeadProxy() as proxy:
        _run(
            browser,
            page,
            [f"--screenshot={out.resolve()}", f"--window-size={window[0]},{window[1]}"],
            proxy,
        )
    if not out.is_file():
        raise RuntimeError(f"the browser wrote no screenshot of {page} at {out}")
    return list(proxy.requests)


def pixel_spread(png: Path) -> float:
    """The standard deviation of a PNG's grey levels, 0 to 1 (0: a blank, single-colour image)."""
    from matplotlib import image

    pixels = np.asarray(image.imread(str(png)), dtype=float)
    grey = pixels[..., :3].mean(axis=-1) if pixels.ndim == 3 else pixels
    return float(grey.std())


def colour_share(png: Path) -> float:
    """The share of a PNG's pixels that are coloured, not grey (channels apart by over 0.2).

    Text is black or grey on white; the sphere and the plots are drawn in colour.
    """
    from matplotlib import image

    pixels = np.asarray(image.imread(str(png)), dtype=float)
    if pixels.ndim != 3:
        return 0.0
    rgb = pixels[..., :3]
    return float(np.mean(rgb.max(axis=-1) - rgb.min(axis=-1) > COLOURED))
