"""The HTML report: one self-contained page whose verdict, gaps and numbers follow the data."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magalign as ma
from broad import TRIALS, load_trial, requires_broad
from magalign.html.page import build_html, heading_error_degrees
from magalign.html.sphere import coverage
from magalign.html.verdict import CAVEAT, FAIL, PASS
from magalign.report import write_html
from magalign.simulation import random_rotations

FIELD = np.array([20_000.0, 1_000.0, 45_000.0])  # nT, an inclination of about 66°
NOISE = 30.0  # nT per axis, a consumer magnetometer's noise
ROWS = 100_000
# The page of four sensors of 1e5 rows: aimed well under 1 MB (plots decimated to 800 points).
SIZE_LIMIT = 600_000
IDS = ("verdict", "sphere", "figure3", "magnitude", "histograms", "numbers", "errors")
# A heading of a calibrated, level-agnostic compass against the true yaw: its noise alone
# (30 nT on a 20 kT horizontal field) gives well under 0.5° RMS.
HEADING_AFTER_DEGREES = 0.5


def _array(rows: int, seed: int, rotations: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Four raw sensors (each its own offset, soft iron and mounting) turned together."""
    rng = np.random.default_rng(seed)
    turns = random_rotations(rows, rng) if rotations is None else rotations
    body = np.einsum("nji,j->ni", turns, FIELD)
    readings = {}
    for k in range(4):
        mount = Rotation.from_euler("xyz", rng.normal(0, 1, 3), degrees=True).as_matrix()
        soft = np.eye(3) + rng.normal(0, 0.03, (3, 3))
        offset = rng.normal(0, 2000, 3)
        raw = (body @ mount.T) @ np.linalg.inv(soft).T + offset
        readings[f"s{k + 1}"] = raw + rng.normal(0, NOISE, (rows, 3))
    return readings


@pytest.fixture(scope="module")
def good() -> tuple[dict[str, np.ndarray], ma.ArrayCalibration]:
    readings = _array(ROWS, seed=1)
    return readings, ma.fit_array(readings, reference="s1", field=float(np.linalg.norm(FIELD)))


def test_page_is_one_file_with_its_elements_and_nothing_fetched(tmp_path, good):
    readings, calibration = good
    path = tmp_path / "report.html"
    assert write_html(path, readings, calibration) == PASS
    html = path.read_text(encoding="utf-8")
    for element in IDS:
        assert f'id="{element}"' in html
    assert "<canvas" in html
    assert 'id="sphere"' in re.search(r"<canvas[^>]*>", html).group(0)
    # No src or href that leaves the file (the SVG namespace is an attribute, not a fetch).
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", html, re.IGNORECASE)
    assert "<link" not in html
    assert "<script src" not in html
    assert "dataset.ready" in html
    assert "unhandledrejection" in html
    assert path.stat().st_size < SIZE_LIMIT
    assert "every statistic uses all rows" in html


def test_good_array_passes_with_no_gaps(good):
    readings, calibration = good
    _, views, overall = build_html(readings, calibration)
    assert overall == PASS
    assert [view.name for view in views] == ["s1", "s2", "s3", "s4"]
    assert all(view.cover.gaps == 0 for view in views)


def test_sensor_moved_since_calibration_is_named(good):
    readings, calibration = good
    moved = dict(readings)
    moved["s3"] = readings["s3"] @ Rotation.from_euler("z", 5, degrees=True).as_matrix().T
    html, views, overall = build_html(moved, calibration)
    assert overall == FAIL
    by_name = {view.name: view for view in views}
    assert by_name["s3"].verdict.level == FAIL
    assert by_name["s3"].verdict.reasons[0].topic == "disagrees"
    assert all(by_name[name].verdict.level == PASS for name in ("s1", "s2", "s4"))
    assert "The sensor that disagrees: <b>s3</b>" in html
    assert 'class="disagrees"' in html
    # The alignment's misfit is that of the data shown (5° is 8.7% of the field), not the one
    # the calibration recorded when it was fitted.
    misfit = [r for r in by_name["s3"].verdict.reasons if r.topic == "alignment: misfit"]
    assert misfit
    share = float(misfit[0].text.split("residual ")[1].split("%")[0])
    assert 5.0 < share < 12.0, misfit[0].text


def _planar(rows: int, seed: int) -> dict[str, np.ndarray]:
    """Two sensors turned about their z axis only (a table-top turn)."""
    rng = np.random.default_rng(seed)
    angle = np.linspace(0.0, 6 * np.pi, rows)
    turns = Rotation.from_euler("z", angle[:, None]).as_matrix()
    body = np.einsum("nji,j->ni", turns, FIELD)
    mount = Rotation.from_euler("xyz", [0.5, -0.3, 1.0], degrees=True).as_matrix()
    return {
        "ref": body + rng.normal(0, NOISE, (rows, 3)),
        "mag": body @ mount + rng.normal(0, NOISE, (rows, 3)),
    }


def test_planar_turn_fails_with_its_gaps_and_the_missing_motion():
    readings = _planar(5_000, seed=2)
    alignment = ma.fit_alignment(
        readings["ref"],
        readings["mag"],
        model="rotation",
        reference_name="ref",
        sensor_name="mag",
    )
    html, views, overall = build_html(readings, alignment)
    assert overall in (FAIL, CAVEAT)
    cover = views[0].cover
    # A turn about z at a fixed inclination stays in one band of ten cells.
    assert cover.gaps >= 80
    assert f'data-gaps="{cover.gaps}"' in html
    assert "+x" in cover.missing_axes
    assert "-z" in cover.missing_axes
    assert "+z" not in cover.missing_axes  # z is near the field: it pointed along it
    assert "nose-down" in html
    assert "upside down" in html


def test_coverage_counts_the_same_cells_as_the_fit():
    rng = np.random.default_rng(3)
    directions = rng.normal(size=(50_000, 3))
    assert coverage(directions).gaps == 0
    assert coverage(np.array([[0.0, 0.0, 1.0]])).gaps == 99


def test_heading_error_follows_the_calibration():
    rng = np.random.default_rng(4)
    rows = 20_000
    angles = np.column_stack(
        [rng.uniform(-0.5, 0.5, rows), rng.uniform(-0.5, 0.5, rows), rng.uniform(-3, 3, rows)]
    )
    # FRD body; NED world: the body sees R^T f with R = Rz(yaw) Ry(pitch) Rx(roll).
    turns = Rotation.from_euler("ZYX", angles[:, ::-1]).as_matrix()
    world = np.array([20_000.0, 0.0, 45_000.0])
    body = np.einsum("nji,j->ni", turns, world) + rng.normal(0, NOISE, (rows, 3))
    error = heading_error_degrees(body, angles)
    assert np.sqrt(np.mean(error**2)) < HEADING_AFTER_DEGREES
    offset = heading_error_degrees(body + np.array([8_000.0, 0.0, 0.0]), angles)
    assert np.sqrt(np.mean(offset**2)) > 5 * HEADING_AFTER_DEGREES


def test_attitude_gives_a_heading_section(good):
    readings, calibration = good
    with_attitude = dict(readings)
    with_attitude["attitude"] = np.zeros((ROWS, 3))
    html, _, _ = build_html(with_attitude, calibration)
    assert 'id="heading"' in html


def test_figures_are_written_as_png(tmp_path, good):
    pytest.importorskip("matplotlib")
    readings, calibration = good
    small = {name: values[:5_000] for name, values in readings.items()}
    write_html(tmp_path / "r.html", small, calibration, figures=tmp_path / "figures")
    written = sorted(p.name for p in (tmp_path / "figures").iterdir())
    assert len(written) == 3 * 4
    assert "s3_figure3.png" in written
    assert all((tmp_path / "figures" / name).read_bytes()[:4] == b"\x89PNG" for name in written)


def test_missing_sensor_is_one_line(good):
    readings, calibration = good
    with pytest.raises(ValueError, match="no sensor 's4'") as caught:
        build_html({k: v for k, v in readings.items() if k != "s4"}, calibration)
    assert "\n" not in str(caught.value)


@requires_broad
def test_broad_trial_shows_its_misfit():
    trial = load_trial(TRIALS[0])
    valid = trial.valid
    reference, sensor = trial.reference_field()[valid], trial.magnetometer[valid]
    alignment = ma.fit_alignment(
        reference, sensor, model="affine", reference_name="optical", sensor_name="imu"
    )
    html, views, _ = build_html({"optical": reference, "imu": sensor}, alignment)
    misfit = [r for r in views[0].verdict.reasons if r.topic == "misfit"]
    assert misfit
    share = 100 * float(np.linalg.norm(alignment.residual_rms)) / alignment.field_rms
    assert f"residual {share:.2g}% of the field" in misfit[0].text
    # The fit is already affine: the advice does not offer the model it used.
    assert "affine model" not in misfit[0].action
    assert "% of the field" in html


def test_rows_with_a_missing_value_are_left_out_and_counted(good):
    readings, calibration = good
    holes = {name: values[:5_000].copy() for name, values in readings.items()}
    holes["s2"][[3, 10, 4_000], 1] = np.nan
    html, views, _ = build_html(holes, calibration)
    assert "(3 with a missing value left out)" in html
    assert all(len(view.before) == 5_000 - 3 for view in views)


@pytest.mark.parametrize("span", [1.0, 2.5, 7.0, 8_500.0, 123_456.0])
def test_axes_get_three_to_seven_ticks(span):
    from magalign.html.plots import _ticks

    ticks = _ticks(-0.45 * span, 0.55 * span)
    assert 3 <= len(ticks) <= 7
    assert all(-0.45 * span <= t <= 0.55 * span for t in ticks)


def test_the_decimation_note_reads_as_english():
    from magalign.html.page import _every

    assert [_every(n) for n in (1, 2, 3, 4, 11, 12, 13, 21, 22, 23, 111)] == [
        "every row", "every 2nd row", "every 3rd row", "every 4th row", "every 11th row",
        "every 12th row", "every 13th row", "every 21st row", "every 22nd row", "every 23rd row",
        "every 111th row",
    ]  # fmt: skip


def test_a_calibration_to_unit_magnitude_is_plotted_relative_to_the_field():
    # Without a field the calibrated readings have magnitude 1: the plots must not call them nT,
    # and the raw ones are shown on the same relative scale.
    readings = _array(3000, seed=3)
    calibration = ma.fit_array(readings, reference="s1")
    html, views, _ = build_html(readings, calibration)
    assert "residual after calibration (× field)" in html
    assert "residual after calibration (nT)" not in html
    for view in views:
        assert np.nanmedian(view.magnitude_before) == pytest.approx(1.0, rel=0.1)
        assert np.nanmedian(view.magnitude_after) == pytest.approx(1.0, rel=0.01)
        assert np.nanmax(np.abs(view.before)) < 1.0  # relative, not thousands of nT
