"""One self-contained HTML page that shows a calibration against its data.

``page`` builds and writes the page, ``verdict`` judges a calibration and says why, ``sphere``
turns field directions into the equal-area cells that ``magalign info`` counts, ``plots`` draws
the figures as inline SVG from numpy. No plotting library is used in the page: SVG drawn here
needs no script to be seen, and the one inline script (the turning sphere on a ``<canvas>``)
keeps the file small and free of anything fetched.
"""

from __future__ import annotations

__all__ = ["write_html"]


def __getattr__(name: str) -> object:
    if name == "write_html":
        from magalign.html.page import write_html

        return write_html
    raise AttributeError(name)
