"""Damaged drone logs keep the command line's contract: exit 0, 1 or 2, one line, no traceback.

DataFlash has no checksums and a ULog's damage can fall anywhere: the example's logs are cut,
overwritten, shortened and padded with noise at seeded places, and ``info``, ``fit --array`` and
the interference fit run on each. Every run must end in exit 0 (the damage was skipped or
harmless), 1 (what is left does not determine a calibration) or 2 (the file is refused), with
at most one line on standard error besides warnings and the field's note, and never a
traceback. A run by hand over 80 such files and these three commands found no violation.
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from magalign.cli import main
from magalign.cli.example import write_examples
from magalign.io.logs import clear_cache

pytest.importorskip("pymavlink")
pytest.importorskip("pyulog")

MUTANTS_PER_LOG = 6
# Lines of standard error that are notes, not the one line of an error.
_NOTES = ("magalign: warning", "IGRF field", "No field")


def _mutated(data: bytes, kind: int, rng: random.Random) -> bytes:
    damaged = bytearray(data)
    if kind == 0:  # cut short, as a log whose card was pulled
        return bytes(damaged[: rng.randrange(len(damaged))])
    if kind == 1:  # bytes overwritten
        for _ in range(rng.randrange(1, 50)):
            damaged[rng.randrange(len(damaged))] = rng.randrange(256)
    elif kind == 2:  # a stretch lost
        start = rng.randrange(len(damaged))
        del damaged[start : start + rng.randrange(1, 5000)]
    else:  # noise written in
        start = rng.randrange(len(damaged))
        damaged[start:start] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
    return bytes(damaged)


@pytest.fixture(scope="module")
def examples(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("examples")
    write_examples(folder)
    return folder


@pytest.mark.parametrize("log", ["flight.bin", "flight.ulg"])
def test_damaged_logs_keep_the_contract(examples, tmp_path, capsys, log):
    rng = random.Random(log)
    data = (examples / log).read_bytes()
    pair = ("compass1", "compass2") if log.endswith(".bin") else ("mag0", "mag1")
    seen: list[int] = []
    for trial in range(MUTANTS_PER_LOG):
        clear_cache()
        path = tmp_path / f"damaged{trial}{Path(log).suffix}"
        path.write_bytes(_mutated(data, trial % 4, rng))
        out = str(tmp_path / f"cal{trial}.json")
        for arguments in (
            ["info", str(path)],
            ["fit", str(path), "--array", "-o", out, "--force", "--quiet"],
            ["fit", str(path), "--reference", pair[0], "--sensor", pair[1], "--model", "affine",
             "--current", "current", "-o", out, "--force", "--quiet"],
        ):  # fmt: skip
            code = main(arguments)
            seen.append(code)
            err = capsys.readouterr().err
            lines = [line for line in err.splitlines() if line and not line.startswith(_NOTES)]
            assert code in (0, 1, 2), (path.name, arguments[0], code, err)
            assert "Traceback" not in err, (path.name, err)
            assert len(lines) <= 1, (path.name, arguments[0], err)
    # The damage reached the fits: some still succeed, some are refused or fail.
    assert 0 in seen
    assert set(seen) - {0}, seen
