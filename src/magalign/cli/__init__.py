"""The ``magalign`` command line: one module per command, shared options in :mod:`.common`.

``magalign.cli:main`` is the program's entry point (:func:`magalign.cli.main.main`).
"""

from magalign.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
