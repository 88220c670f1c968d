"""The human summaries of results, written by the presentation layer and reached from here.

The results live below the presentation layer (:mod:`magalign.report`), which writes their
summaries and so may not be imported from them. It registers its writers here when it is
imported (the package imports it), and each result's ``summary()`` looks its writer up: the
Python summary and the command line's are the same text.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["register_summary", "summary_of"]

_WRITERS: dict[str, Callable[[Any], str]] = {}


def register_summary(kind: str, writer: Callable[[Any], str]) -> None:
    """Record ``writer`` as the summary of results of the class named ``kind``."""
    _WRITERS[kind] = writer


def summary_of(result: object) -> str:
    """The summary of ``result`` by its registered writer.

    Raises
    ------
    TypeError
        For a result of a class that has no writer.
    """
    writer = _WRITERS.get(type(result).__name__)
    if writer is None:
        raise TypeError(f"No summary is written for {type(result).__name__} results.")
    return writer(result)
