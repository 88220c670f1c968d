"""One version of magalign in a process of its own, timing ``fit_alignment`` on request.

The child of ``bench_fit.py --against``: two of these run at a time, each importing the package
from its own ``src`` folder (the first argument), so that two versions of the same package never
meet in one interpreter. They receive the same arrays through ``.npy`` files and time one fit
per request, so that the parent can interleave the two.

Protocol: one JSON object per line on standard input, one reply per line on standard output.

- at start, the reply ``{"version": ..., "file": ...}``: what was imported, from where;
- ``{"load": [REFERENCE.npy, SENSOR.npy], "warm": [[MODEL, METHOD], ...]}``: map both arrays
  (read-only), touch every page, and fit each case once on a few rows; ``{"rows": N}``;
- ``{"fit": [MODEL, METHOD]}``: one ``fit_alignment`` timed; ``{"seconds": S, "matrix": H}``;
- end of input: exit.

Run by ``bench_fit.py``, not by hand: ``python benchmarks/fit_child.py SRC``.
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path


def main() -> None:
    source = Path(sys.argv[1]).resolve()
    # The given src ahead of everything, the installed package included.
    sys.path.insert(0, str(source))
    import numpy as np

    import magalign as ma

    where = Path(ma.__file__).resolve()
    if source not in where.parents:
        sys.exit(f"magalign was imported from {where}, not from {source}")
    warnings.simplefilter("ignore", ma.CalibrationWarning)
    reply({"version": ma.__version__, "file": str(where)})
    reference = sensor = None
    for line in sys.stdin:
        request = json.loads(line)
        if "load" in request:
            # Mapped, not read: every child of every round fits the very same pages (the
            # file's, in the page cache), and none spends its start on a copy of its own.
            reference, sensor = (np.load(path, mmap_mode="r") for path in request["load"])
            float(reference.sum() + sensor.sum())  # the pages mapped before any fit is timed
            for model, method in request.get("warm", ()):
                # First calls (lazy imports, caches) on a few rows, not timed.
                ma.fit_alignment(reference[:10_000], sensor[:10_000], model=model, method=method)
            reply({"rows": len(sensor)})
        elif "fit" in request:
            model, method = request["fit"]
            start = time.perf_counter()
            fit = ma.fit_alignment(reference, sensor, model=model, method=method)
            seconds = time.perf_counter() - start
            reply({"seconds": seconds, "matrix": np.asarray(fit.matrix).tolist()})
        else:
            sys.exit(f"unknown request {request!r}")


def reply(message: dict[str, object]) -> None:
    print(json.dumps(message), flush=True)


if __name__ == "__main__":
    main()
