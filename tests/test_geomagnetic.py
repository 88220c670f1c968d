"""The field magnitude from the IGRF model, and its use by ``magalign fit --array``."""

from __future__ import annotations

import numpy as np
import pytest

from magalign.cli import main
from magalign.geomagnetic import field_magnitude
from magalign.io.files import write_sensors
from magalign.simulation import simulate_array

pytest.importorskip("ppigrf")

# The main field's magnitude at mid-northern latitudes is 48,000-51,000 nT, near the poles
# 55,000-60,000 nT and in the South Atlantic Anomaly as low as 22,000 nT.
MID_LATITUDE_RANGE_NT = (48_000.0, 51_000.0)


def test_field_is_of_the_right_size_where_it_is_known():
    low, high = MID_LATITUDE_RANGE_NT
    assert low < field_magnitude(52.0, 10.0, 100.0, "2025-06-01") < high
    assert field_magnitude(-26.0, -50.0, 0.0, "2025-06-01") < 25_000.0  # the anomaly
    assert field_magnitude(80.0, 0.0, 0.0, "2025-06-01") > 55_000.0
    # The field weakens with height as (R / (R + h))³ to first order: about 0.15 % per 10 km.
    ratio = field_magnitude(52.0, 10.0, 10_000.0, "2025-06-01") / field_magnitude(
        52.0, 10.0, 0.0, "2025-06-01"
    )
    assert ratio == pytest.approx((6371.0 / 6381.0) ** 3, rel=2e-3)


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ((95.0, 0.0, 0.0, "2025-01-01"), "latitude"),
        ((0.0, 0.0, 1e7, "2025-01-01"), "altitude"),
        ((0.0, 0.0, 0.0, "14/12/2025"), "YYYY-MM-DD"),
    ],
)
def test_bad_location_or_date_is_refused(arguments, message):
    with pytest.raises(ValueError, match=message):
        field_magnitude(*arguments)


def test_array_fit_with_location_and_date(tmp_path, capsys):
    field = field_magnitude(52.0, 10.0, 100.0, "2026-12-14")
    sim = simulate_array(2000, sensors=2, noise=0.2, field=field, rng=3)
    data = tmp_path / "raw.parquet"
    write_sensors(data, sim.readings)
    cal = tmp_path / "array.json"
    assert (
        main(
            [
                "fit",
                str(data),
                "--array",
                "--location",
                "52,10,100",
                "--date",
                "2026-12-14",
                "-o",
                str(cal),
            ]
        )
        == 0
    )
    assert "IGRF field magnitude" in capsys.readouterr().err
    from magalign import load

    calibration = load(cal)
    corrected = calibration.apply(sim.readings)
    np.testing.assert_allclose(np.linalg.norm(corrected["s2"], axis=1), field, rtol=1e-4)
    assert (
        main(
            [
                "fit",
                str(data),
                "--reference",
                "s1",
                "--sensor",
                "s2",
                "--field",
                "5e4",
                "-o",
                str(tmp_path / "x.json"),
            ]
        )
        == 2
    )
    assert "go with --array" in capsys.readouterr().err
