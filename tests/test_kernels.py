"""The compiled kernels against the numpy path, and when each is used.

``MAGALIGN_KERNELS=numba`` sends arrays of every size through the kernels, so that awkward small
inputs can be compared with the numpy path (``numpy``) on the same rows. The two sum in
different orders, so they agree to rounding, not bit for bit: a sum of ``n`` products differs
by about ``n`` ulps of its largest term at worst, far inside the tolerances below. The kernels'
tests are skipped without numba; those of the dispatch run everywhere.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

import magalign as ma
from magalign.reductions import _kernels
from magalign.reductions._blocks import BLOCK_ROWS
from magalign.reductions.batches import FINE_CHUNK_ROWS
from magalign.reductions.linear import LinearMoments

# Relative agreement of two sums of the same products added in different orders: each of n
# terms rounds once (2⁻⁵³ ≈ 1.1e-16), so n ≤ 1.4e5 terms differ by at most ~1.6e-11 of the sum
# of magnitudes, and by ~1e-13 typically (random rounding errors grow as √n).
SUM_TOLERANCE = 1e-11
# A fitted matrix or offset agrees more closely than the moments it is solved from: the solve
# is well conditioned for a field turned in every direction.
SOLUTION_TOLERANCE = 1e-12
# Ulps of |r| by which one path's residual r - C0 x may differ from the other's: three products
# and three sums, each rounded once (or fused), on numbers up to |r|.
RESIDUAL_ULPS = 8
# apply: each output is a sum of three products and an offset, rounded once or twice apiece.
APPLY_TOLERANCE = 1e-15
FIELD = 50_000.0  # nT


def rows(n: int, *, seed: int = 0, offset: float = 200.0) -> tuple[np.ndarray, np.ndarray]:
    """A sensor turned in every direction in a 50,000 nT field and a reference 1 nT noisy."""
    rng = np.random.default_rng(seed)
    directions = rng.standard_normal((n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    sensor = FIELD * directions + rng.normal(0.0, 1.0, (n, 3))
    matrix = ma.euler_to_matrix(1.0, -0.5, 0.7, degrees=True) * 1.02
    reference = sensor @ matrix.T + np.array([offset, -offset, offset / 2])
    return reference + rng.normal(0.0, 1.0, (n, 3)), sensor


def moments(setting: str, monkeypatch: pytest.MonkeyPatch, *args: object, **options: object):  # type: ignore[no-untyped-def]
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, setting)
    return LinearMoments.from_chunk(*args, **options)  # type: ignore[arg-type]


def assert_within(found: np.ndarray, expected: np.ndarray, bound: np.ndarray | float) -> None:
    """Each entry within its own bound of the expected one."""
    excess = np.abs(np.asarray(found) - expected) - bound
    assert np.all(excess <= 0.0), f"off by up to {excess.max():.3g} beyond the bound"


def assert_same_moments(a: LinearMoments, b: LinearMoments, reference: np.ndarray) -> None:
    """Both statistics describe the same rows about the same anchor, to rounding.

    Each path rounds each residual ``e = r - C0 x`` on its own, by a few ulps of ``|r|``
    (:data:`RESIDUAL_ULPS`); sums of products with ``e`` differ by that times their other
    factor, as well as by the order in which they are added (:data:`SUM_TOLERANCE`).
    """
    assert (a.count, a.intercept, a.current) == (b.count, b.intercept, b.current)
    assert b.weight == pytest.approx(a.weight, rel=SUM_TOLERANCE)
    np.testing.assert_array_equal(a.anchor, b.anchor)  # both from the same first-block solve
    rounding = RESIDUAL_ULPS * np.finfo(float).eps * np.abs(reference).max()  # nT, per row
    spread = np.sqrt(a.count) * rounding  # √(Σ δe²) over the rows
    scale = np.sqrt(np.abs(np.diag(a.gram)))
    assert_within(b.gram, a.gram, SUM_TOLERANCE * np.outer(scale, scale))
    residual_scale = np.sqrt(np.abs(np.diag(a.residual)))
    # |Σ w x δe| ≤ √(Σ w x²) √(Σ δe²) (Cauchy-Schwarz), and likewise for Σ w e e.
    assert_within(
        b.residual_regressor,
        a.residual_regressor,
        np.outer(scale, SUM_TOLERANCE * residual_scale + spread),
    )
    assert_within(
        b.residual,
        a.residual,
        SUM_TOLERANCE * np.outer(residual_scale, residual_scale)
        + spread * np.add.outer(residual_scale, residual_scale)
        + spread**2,
    )
    solution = a.solution()
    assert_within(b.solution(), solution, SOLUTION_TOLERANCE * np.abs(solution).max())
    assert a.blocks is not None
    assert b.blocks is not None
    np.testing.assert_array_equal(b.blocks.rows, a.blocks.rows)
    np.testing.assert_allclose(b.blocks.weight, a.blocks.weight, rtol=SUM_TOLERANCE)
    block_scale = np.sqrt(np.abs(np.diagonal(a.blocks.gram, axis1=1, axis2=2)))
    assert_within(
        b.blocks.gram,
        a.blocks.gram,
        SUM_TOLERANCE * block_scale[:, :, None] * block_scale[:, None, :],
    )
    # The blocks' scores at the solution, P_b - G_b Δᵀ: what the long-run covariance uses.
    delta = np.abs(solution - a.anchor)
    block_spread = np.sqrt(a.blocks.rows)[:, None, None] * rounding
    assert_within(
        b.blocks.scores(solution, b.anchor),
        a.blocks.scores(solution, a.anchor),
        block_scale[:, :, None] * block_spread
        + SUM_TOLERANCE * (np.abs(a.blocks.gram) @ delta.T + np.abs(a.blocks.residual_regressor)),
    )


# --- the dispatch, with or without numba ------------------------------------------------------


def test_unknown_setting_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "fast")
    with pytest.raises(ValueError, match=r"MAGALIGN_KERNELS='fast' is not one of auto, numpy"):
        _kernels.compiled(10**7)


def test_numpy_setting_and_small_arrays_use_numpy(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numpy")
    assert _kernels.compiled(10**8) is None
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "auto")
    assert _kernels.compiled(_kernels.KERNEL_MIN_ROWS) is None
    monkeypatch.delenv(_kernels.KERNELS_VARIABLE)
    assert _kernels.compiled(_kernels.KERNEL_MIN_ROWS) is None


def test_numba_setting_without_numba_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_kernels, "_module", None)
    monkeypatch.setitem(sys.modules, "magalign.reductions._compiled", None)  # import fails
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "auto")
    assert _kernels.compiled(10**8) is None  # auto: numpy, silently
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numba")
    with pytest.raises(ValueError, match=r"needs numba: pip install 'magalign\[fast\]'"):
        _kernels.compiled(10)


def test_import_and_a_small_fit_do_not_import_numba() -> None:
    script = (
        "import sys, warnings\n"
        "import magalign as ma\n"
        "assert 'numba' not in sys.modules, 'import magalign imported numba'\n"
        "sim = ma.simulate(5000, misalignment=[0.01, 0.02, 0.03], noise=1.0, rng=0)\n"
        "with warnings.catch_warnings():\n"
        "    warnings.simplefilter('ignore')\n"
        "    fit = ma.fit_alignment(sim.reference, sim.sensor, model='affine', method='lstsq')\n"
        "fit.apply(sim.sensor)\n"
        "assert 'numba' not in sys.modules, 'a small fit imported numba'\n"
    )
    environment = {k: v for k, v in os.environ.items() if k != _kernels.KERNELS_VARIABLE}
    subprocess.run([sys.executable, "-c", script], check=True, env=environment, timeout=120)


# --- the kernels against the numpy path -------------------------------------------------------

numba = pytest.importorskip("numba")

LENGTHS = (1, 5, 127, BLOCK_ROWS - 1, BLOCK_ROWS + 1, 3 * BLOCK_ROWS + 17)


@pytest.mark.parametrize("n", LENGTHS)
@pytest.mark.parametrize("intercept", [False, True])
def test_moments_agree_for_awkward_lengths(
    n: int, intercept: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    reference, sensor = rows(n, seed=n)
    expected = moments("numpy", monkeypatch, reference, sensor, intercept=intercept)
    found = moments("numba", monkeypatch, reference, sensor, intercept=intercept)
    assert_same_moments(expected, found, reference)


def test_moments_agree_past_the_fine_blocks_with_weights_and_a_current(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A chunk long enough for coarse blocks, zero weights in places, a current regressor."""
    n = FINE_CHUNK_ROWS + 3 * BLOCK_ROWS + 5
    reference, sensor = rows(n, seed=1)
    rng = np.random.default_rng(2)
    weights = rng.uniform(0.0, 2.0, n)
    weights[rng.random(n) < 0.1] = 0.0
    weights[BLOCK_ROWS : 2 * BLOCK_ROWS] = 0.0  # a whole block without weight: not logged
    current = rng.normal(0.0, 3.0, n)
    reference = reference + np.outer(current, [40.0, -25.0, 10.0])
    for intercept in (False, True):
        options = {"intercept": intercept, "current": current}
        expected = moments("numpy", monkeypatch, reference, sensor, weights, **options)
        found = moments("numba", monkeypatch, reference, sensor, weights, **options)
        assert_same_moments(expected, found, reference)
        assert found.count == np.count_nonzero(weights)


def test_first_blocks_without_weight_and_an_anchor_given(monkeypatch: pytest.MonkeyPatch) -> None:
    n = 4 * BLOCK_ROWS
    reference, sensor = rows(n, seed=3)
    weights = np.ones(n)
    weights[: 2 * BLOCK_ROWS + 10] = 0.0  # the anchor comes from the third block
    expected = moments("numpy", monkeypatch, reference, sensor, weights, intercept=True)
    found = moments("numba", monkeypatch, reference, sensor, weights, intercept=True)
    assert_same_moments(expected, found, reference)
    # A later chunk, about the anchor of the first.
    later_reference, later_sensor = rows(n, seed=4)
    hints = expected.hints({})
    second = moments("numpy", monkeypatch, later_reference, later_sensor, intercept=True, **hints)
    third = moments("numba", monkeypatch, later_reference, later_sensor, intercept=True, **hints)
    assert_same_moments(second, third, later_reference)


def test_views_fortran_order_and_large_offsets(monkeypatch: pytest.MonkeyPatch) -> None:
    reference, sensor = rows(2 * BLOCK_ROWS + 301, seed=5, offset=1e6)
    expected = moments("numpy", monkeypatch, reference, sensor, intercept=True)
    for ref, sen in (
        (np.asfortranarray(reference), np.asfortranarray(sensor)),
        (np.asfortranarray(reference), sensor),
    ):
        assert_same_moments(
            expected, moments("numba", monkeypatch, ref, sen, intercept=True), reference
        )
    wide_reference = np.repeat(reference, 2, axis=0)[::2]  # strided views, every other row
    wide_sensor = np.hstack([sensor, sensor])[:, 1:4]  # columns 1-3 of six: not contiguous
    wide_sensor[:] = sensor
    found = moments("numba", monkeypatch, wide_reference, wide_sensor, intercept=True)
    assert_same_moments(expected, found, reference)


def test_poor_anchor_falls_back_to_the_numpy_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stationary start: the first block's anchor cannot fit the turning rows after it."""
    n = 4 * BLOCK_ROWS
    reference, sensor = rows(n, seed=6)
    rng = np.random.default_rng(7)
    still = np.array([30_000.0, 20_000.0, 30_000.0])
    sensor[:BLOCK_ROWS] = still + rng.normal(0.0, 1.0, (BLOCK_ROWS, 3))
    matrix = ma.euler_to_matrix(1.0, -0.5, 0.7, degrees=True) * 1.02
    reference[:BLOCK_ROWS] = sensor[:BLOCK_ROWS] @ matrix.T + rng.normal(0.0, 1.0, (BLOCK_ROWS, 3))
    expected = moments("numpy", monkeypatch, reference, sensor, intercept=False)
    found = moments("numba", monkeypatch, reference, sensor, intercept=False)
    # The anchor moved: the check fired, and the numpy loop summed the chunk, digit for digit.
    first_block = moments(
        "numpy", monkeypatch, reference[:BLOCK_ROWS], sensor[:BLOCK_ROWS], intercept=False
    )
    assert not np.array_equal(expected.anchor, first_block.anchor)
    for name in ("gram", "anchor", "residual", "residual_regressor"):
        np.testing.assert_array_equal(getattr(found, name), getattr(expected, name))


def test_non_finite_rows_give_non_finite_moments(monkeypatch: pytest.MonkeyPatch) -> None:
    reference, sensor = rows(2 * BLOCK_ROWS, seed=8)
    sensor[BLOCK_ROWS + 3, 1] = np.nan
    found = moments("numba", monkeypatch, reference, sensor, intercept=True)
    assert not found.is_finite()


@pytest.mark.parametrize("model", ["linear", "affine", "rotation"])
def test_fits_agree(model: str, monkeypatch: pytest.MonkeyPatch) -> None:
    reference, sensor = rows(5 * BLOCK_ROWS + 11, seed=9)
    fits = {}
    for setting in ("numpy", "numba"):
        monkeypatch.setenv(_kernels.KERNELS_VARIABLE, setting)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ma.CalibrationWarning)
            fits[setting] = ma.fit_alignment(reference, sensor, model=model, method="lstsq")
    expected, found = fits["numpy"], fits["numba"]
    assert_within(found.matrix, expected.matrix, SOLUTION_TOLERANCE)
    assert_within(found.offset, expected.offset, 1e-7)  # nT
    np.testing.assert_allclose(found.residual_rms, expected.residual_rms, rtol=1e-9)
    assert expected.covariance is not None
    assert found.covariance is not None
    np.testing.assert_allclose(found.covariance, expected.covariance, rtol=1e-6)
    assert found.covariance_kind == expected.covariance_kind


def test_kernel_uses_several_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    if (os.cpu_count() or 1) < 2 or os.environ.get("NUMBA_NUM_THREADS") == "1":
        pytest.skip("one processor, or one thread asked for")
    assert numba.get_num_threads() > 1
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numba")
    kernels = _kernels.compiled(1)
    assert kernels is not None
    reference, sensor = rows(16 * BLOCK_ROWS, seed=10)
    coefficients = np.asfortranarray(np.eye(3))
    _, counts, threads = _kernels.block_moments(
        kernels, reference, sensor, None, None, coefficients, 0, BLOCK_ROWS
    )
    assert counts.sum() == len(sensor)
    assert len(set(threads.tolist())) > 1


def intrinsic_calibration() -> ma.Intrinsic:
    rng = np.random.default_rng(11)
    directions = rng.standard_normal((4000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    raw = FIELD * directions @ np.diag([1.1, 0.95, 1.02]).T + [300.0, -200.0, 100.0]
    raw += rng.normal(0.0, 1.0, raw.shape)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.CalibrationWarning)
        return ma.fit_intrinsic(raw, field=FIELD)


@pytest.mark.parametrize("layout", ["C", "F", "view"])
def test_apply_agrees(layout: str, monkeypatch: pytest.MonkeyPatch) -> None:
    _, sensor = rows(3 * 1000 + 7, seed=12)
    values = {"C": sensor, "F": np.asfortranarray(sensor), "view": np.repeat(sensor, 2, 0)[::2]}
    reference, small = rows(3000, seed=13)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.CalibrationWarning)
        alignment = ma.fit_alignment(reference, small, model="affine", method="lstsq")
    for calibration in (alignment, intrinsic_calibration()):
        monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numpy")
        expected = calibration.apply(sensor)
        monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numba")
        found = calibration.apply(values[layout])
        assert found.shape == expected.shape
        assert found.flags.c_contiguous
        assert_within(found, expected, APPLY_TOLERANCE * np.abs(expected).max() * 4)
        np.testing.assert_array_equal(calibration.apply(sensor[0]), expected[0])  # one (3,) row


def test_apply_with_a_current_agrees(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(14)
    n = 4000
    current = rng.normal(0.0, 5.0, n)
    sim = ma.simulate(
        n,
        misalignment=[0.01, -0.02, 0.03],
        noise=1.0,
        rng=15,
        current=current,
        interference=[30.0, -20.0, 10.0],
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.CalibrationWarning)
        fit = ma.fit_alignment(
            sim.reference, sim.sensor, model="affine", method="lstsq", current=sim.current
        )
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numpy")
    expected = fit.apply(sim.sensor, current=sim.current)
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numba")
    found = fit.apply(sim.sensor, current=sim.current)
    assert_within(found, expected, APPLY_TOLERANCE * 8 * np.abs(expected).max())
    with pytest.raises(ValueError, match="give it as"):
        fit.apply(sim.sensor)


@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan])
def test_apply_refuses_non_finite_readings_alike(
    bad: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    _, sensor = rows(5000, seed=16)
    sensor[1234, 2] = bad
    calibration = intrinsic_calibration()
    messages = []
    for setting in ("numpy", "numba"):
        monkeypatch.setenv(_kernels.KERNELS_VARIABLE, setting)
        with pytest.raises(ValueError, match="the first in row 1234") as caught:
            calibration.apply(sensor)
        messages.append(str(caught.value))
    assert messages[0] == messages[1]


def test_threads_of_the_caller_take_turns(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two Python threads summing at once (numba's workqueue would abort the process)."""
    from concurrent.futures import ThreadPoolExecutor

    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numba")
    reference, sensor = rows(4 * BLOCK_ROWS, seed=17)
    expected = LinearMoments.from_chunk(reference, sensor, intercept=True)
    with ThreadPoolExecutor(4) as pool:
        results = list(
            pool.map(
                lambda _: LinearMoments.from_chunk(reference, sensor, intercept=True), range(8)
            )
        )
    for result in results:
        np.testing.assert_array_equal(result.gram, expected.gram)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork")
def test_a_forked_child_can_use_the_kernels(monkeypatch: pytest.MonkeyPatch) -> None:
    """After the parent used them (GNU OpenMP would terminate the child)."""
    if os.environ.get("NUMBA_THREADING_LAYER") or numba.config.THREADING_LAYER not in (
        "default",
        "forksafe",
    ):
        pytest.skip("numba's threading layer was chosen by the environment")
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numba")
    reference, sensor = rows(4 * BLOCK_ROWS, seed=18)
    expected = LinearMoments.from_chunk(reference, sensor, intercept=True).count
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # fork with threads running
        pid = os.fork()
    if pid == 0:  # the child: exit 0 only if the kernel ran and counted every row
        try:
            count = LinearMoments.from_chunk(reference, sensor, intercept=True).count
            os._exit(0 if count == expected else 3)
        finally:
            os._exit(4)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status)
    assert os.WEXITSTATUS(status) == 0


def test_read_only_inputs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Memory maps and Arrow buffers are read-only: the kernels take them as they are."""
    reference, sensor = rows(2 * BLOCK_ROWS + 9, seed=19)
    weights = np.linspace(0.5, 1.5, len(sensor))
    expected = moments("numpy", monkeypatch, reference, sensor, weights, intercept=True)
    for array in (reference, sensor, weights):
        array.flags.writeable = False
    found = moments("numba", monkeypatch, reference, sensor, weights, intercept=True)
    assert_same_moments(expected, found, reference)
    calibration = intrinsic_calibration()
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numpy")
    mapped = calibration.apply(sensor)
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numba")
    assert_within(calibration.apply(sensor), mapped, 4 * APPLY_TOLERANCE * np.abs(mapped).max())


def test_unaligned_fields_of_a_packed_record_take_the_numpy_path(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    reference, sensor = rows(BLOCK_ROWS + 3, seed=20)
    packed = np.zeros(len(sensor), dtype=[("flag", "u1"), ("r", "f8", 3), ("s", "f8", 3)])
    packed["r"], packed["s"] = reference, sensor
    assert not packed["s"].flags.aligned
    expected = moments("numpy", monkeypatch, reference, sensor, intercept=True)
    found = moments("numba", monkeypatch, packed["r"], packed["s"], intercept=True)
    np.testing.assert_array_equal(found.gram, expected.gram)  # the numpy loop itself
    calibration = intrinsic_calibration()
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numpy")
    mapped = calibration.apply(sensor)
    monkeypatch.setenv(_kernels.KERNELS_VARIABLE, "numba")
    np.testing.assert_array_equal(calibration.apply(packed["s"]), mapped)
