"""The report page: one self-contained HTML file of a calibration against its data.

The page holds no link to anything outside it (no CDN, no font, nothing fetched): its styles and
its one script are inline, its plots are inline SVG drawn in Python (:mod:`magalign.html.plots`,
seen without any script), and only the turning sphere of directions is drawn by the script, on a
``<canvas>``, from the cells of :mod:`magalign.html.sphere`. No plotting library: a bundle such
as plotly's weighs megabytes, and the page must stay well under one. Data are decimated for the
plots (the page says by how much); every statistic is taken on the full data.

For a test in a browser the page has stable ids (``verdict``, ``sphere``, ``figure3``,
``magnitude``, ``histograms``, ``numbers``, ``heading``), writes any script error into
``<pre id="errors">`` and sets ``document.body.dataset.ready = "1"`` once the sphere is drawn.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from html import escape
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._atomic import atomic_path, write_text_atomically
from magalign._version import __version__
from magalign.calibration.alignment import Alignment
from magalign.calibration.array import ArrayCalibration
from magalign.calibration.intrinsic import Intrinsic
from magalign.errors import option
from magalign.estimators.consistency import CompassConsistency, compare_compasses
from magalign.html import plots
from magalign.html.sphere import COVERAGE_BANDS, COVERAGE_SECTORS, Coverage, coverage
from magalign.html.verdict import FAIL, PASS, Reason, Verdict, judge, remedies_for, worst
from magalign.rotation import matrix_to_euler
from magalign.units import scale_between

__all__ = ["ATTITUDE_COLUMNS", "SPHERE_POINTS", "build_html", "write_html"]

SPHERE_POINTS = 600
"""Field directions drawn on the sphere per sensor, beside its cells: enough to see the path."""

ATTITUDE_COLUMNS = ("roll", "pitch", "yaw")
"""Columns of an attitude in a recording (a drone log's table has them), degrees."""

Calibration = Alignment | Intrinsic | ArrayCalibration


@dataclass
class _View:
    """What the page shows of one sensor: its data before and after, and its verdict."""

    name: str
    before: NDArray[np.float64]  # residual components before, (N, 3)
    after: NDArray[np.float64]  # and after
    magnitude_before: NDArray[np.float64]
    magnitude_after: NDArray[np.float64]
    expected: NDArray[np.float64] | float | None
    cover: Coverage
    directions: NDArray[np.float64]
    verdict: Verdict
    numbers: list[tuple[str, str]] = field(default_factory=list)
    calibrated: NDArray[np.float64] | None = None
    raw: NDArray[np.float64] | None = None
    # The plots' unit where it is not the data's: a calibration to unit magnitude (no field)
    # has its before and after both shown relative to the field.
    unit_label: str | None = None


def _radial(values: NDArray[np.float64], magnitude: float) -> NDArray[np.float64]:
    """The residual of ``values`` from a sphere of radius ``magnitude``, along each direction."""
    norms = np.linalg.norm(values, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(values - magnitude * values / norms, dtype=np.float64)


def _rms(values: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(np.sqrt(np.nanmean(np.square(values), axis=0)), dtype=np.float64)


def _matrix_text(matrix: NDArray[np.float64]) -> str:
    return "<br>".join(" ".join(f"{v:+.6f}" for v in row) for row in matrix)


def _triplet(values: NDArray[np.float64], digits: str = ".4g") -> str:
    return "(" + ", ".join(f"{v:{digits}}" for v in values) + ")"


def _common_numbers(
    matrix: NDArray[np.float64], offset: NDArray[np.float64], unit: str, condition: float
) -> list[tuple[str, str]]:
    rows = [("matrix", _matrix_text(matrix)), (f"offset ({unit})", _triplet(offset))]
    if not np.allclose(matrix, matrix.T):
        # A symmetric matrix (an intrinsic's soft iron) turns nothing: its nearest rotation is
        # the identity, so its angles would say nothing.
        euler = matrix_to_euler(matrix, degrees=True)
        rows.append(("Euler angles of the nearest rotation (°)", _triplet(euler, "+.4f")))
    rows.append(("condition number", f"{condition:.4g}"))
    return rows


def _intrinsic_view(name: str, raw: NDArray[np.float64], intrinsic: Intrinsic, unit: str) -> _View:
    calibrated = intrinsic.apply(raw, unit=unit)
    expected = 1.0
    if intrinsic.field is not None:
        expected = intrinsic.field * (
            1.0 if unit == intrinsic.unit else scale_between(intrinsic.unit, unit)
        )
    scale_raw = float(np.nanmedian(np.linalg.norm(raw, axis=1)))
    after = _radial(calibrated, expected)
    cover = coverage(calibrated)
    offset = intrinsic.offset
    verdict = judge(
        coverage=cover,
        residual_rms=_rms(after),
        field_rms=expected,
        unit=unit,
        warnings=intrinsic.warnings,
        n_samples=intrinsic.n_samples,
        n_outliers=intrinsic.n_outliers,
        matrix=intrinsic.matrix,
        offset=offset,
        remedies=remedies_for("affine", intrinsic.loss, True),  # its model has an offset
    )
    numbers = _common_numbers(intrinsic.matrix, offset, intrinsic.unit, intrinsic.condition_number)
    numbers += [
        (f"residual RMS of the magnitude ({intrinsic.unit})", f"{intrinsic.residual_rms:.4g}"),
        ("magnitude spread", f"{intrinsic.magnitude_spread:.3g}"),
        ("coverage (fit's own)", f"{intrinsic.coverage:.3g}"),
        ("converged", f"{intrinsic.converged} in {intrinsic.iterations} iterations"),
    ]
    # Without a field the calibrated readings are of unit magnitude: the raw ones are shown
    # relative to their median magnitude, so that before and after share one scale.
    return _View(
        name,
        _radial(raw, scale_raw) / (scale_raw if intrinsic.field is None else 1.0),
        after,
        np.linalg.norm(raw, axis=1) / (scale_raw if intrinsic.field is None else 1.0),
        np.linalg.norm(calibrated, axis=1),
        expected,
        cover,
        calibrated,
        verdict,
        numbers,
        calibrated,
        raw,
        unit_label=RELATIVE_UNIT if intrinsic.field is None else None,
    )


def _alignment_reasons(
    alignment: Alignment,
    cover: Coverage | None,
    residual: NDArray[np.float64],
    reference: NDArray[np.float64],
) -> Verdict:
    # The misfit of the data shown, which need not be those the calibration was fitted on.
    rows = np.isfinite(residual).all(axis=1) & np.isfinite(reference).all(axis=1)
    residual_rms = np.sqrt(np.mean(residual[rows] ** 2, axis=0)) if rows.any() else None
    field_rms = (
        float(np.sqrt(np.mean(np.sum(reference[rows] ** 2, axis=1)))) if rows.any() else None
    )
    return judge(
        coverage=cover,
        residual_rms=alignment.residual_rms if residual_rms is None else residual_rms,
        field_rms=alignment.field_rms if field_rms is None else field_rms,
        unit=alignment.unit,
        warnings=alignment.warnings,
        excitation_ratio=alignment.excitation_ratio,
        reference_noise=alignment.reference_noise,
        sensor_noise=alignment.sensor_noise,
        n_samples=alignment.n_samples,
        n_outliers=alignment.n_outliers,
        delay_samples=alignment.delay_samples,
        delay_stderr_samples=alignment.delay_stderr_samples,
        remedies=remedies_for(alignment.model, alignment.loss, alignment.delay_samples is not None),
    )


def _alignment_numbers(alignment: Alignment) -> list[tuple[str, str]]:
    numbers = _common_numbers(
        alignment.matrix, alignment.offset, alignment.unit, alignment.condition_number
    )
    stderr = alignment.euler_stderr_degrees
    if stderr is not None:
        numbers.append(("standard errors of the Euler angles (°)", _triplet(stderr, ".2g")))
    elif alignment.stderr is not None:
        numbers.append(("standard errors of the matrix", _triplet(alignment.stderr[:9], ".2g")))
    numbers.append((f"residual RMS per axis ({alignment.unit})", _triplet(alignment.residual_rms)))
    for label, value in (
        ("reference noise", alignment.reference_noise),
        ("sensor noise", alignment.sensor_noise),
        ("field RMS", alignment.field_rms),
    ):
        if value is not None:
            numbers.append((f"{label} ({alignment.unit})", f"{value:.4g}"))
    if alignment.excitation_ratio is not None:
        numbers.append(("excitation ratio", f"{alignment.excitation_ratio:.3g}"))
    numbers.append(
        (
            "model, method, covariance",
            f"{alignment.model}, {alignment.method}, {alignment.covariance_kind}",
        )
    )
    return numbers


def _alignment_view(
    name: str,
    reference: NDArray[np.float64],
    sensor: NDArray[np.float64],
    alignment: Alignment,
    unit: str,
) -> _View:
    calibrated = alignment.apply(sensor, unit=unit)
    cover = coverage(calibrated)
    return _View(
        name,
        reference - sensor,
        reference - calibrated,
        np.linalg.norm(sensor, axis=1),
        np.linalg.norm(calibrated, axis=1),
        np.linalg.norm(reference, axis=1),
        cover,
        calibrated,
        _alignment_reasons(alignment, cover, reference - calibrated, reference),
        _alignment_numbers(alignment),
        calibrated,
        sensor,
    )


def _array_views(
    readings: Mapping[str, NDArray[np.float64]], calibration: ArrayCalibration, unit: str
) -> tuple[list[_View], CompassConsistency | None]:
    missing = [name for name in calibration.sensors if name not in readings]
    if missing:
        raise ValueError(
            f"the data hold no sensor {missing[0]!r} of the calibration; give its columns with "
            f"{option('columns')}."
        )
    chosen = {name: readings[name] for name in calibration.sensors}
    calibrated = calibration.apply(chosen, unit=unit)
    reference = calibration.reference
    views = []
    for name in calibration.sensors:
        view = _intrinsic_view(name, chosen[name], calibration.intrinsics[name], unit)
        # The heading needs the array's frame (a compass mounted turned reads another heading).
        view.calibrated = calibrated[name]
        alignment = calibration.alignments.get(name)
        if alignment is not None and name != reference:
            view.before = chosen[reference] - chosen[name]
            if view.unit_label is not None:  # calibrated to unit magnitude: before likewise
                view.before = view.before / float(
                    np.nanmedian(np.linalg.norm(chosen[reference], axis=1))
                )
            view.after = calibrated[reference] - calibrated[name]
            aligned = _alignment_reasons(alignment, None, view.after, calibrated[reference])
            reasons = view.verdict.reasons + tuple(
                Reason(r.level, f"alignment: {r.topic}", r.text, r.action) for r in aligned.reasons
            )
            view.verdict = Verdict(worst([r.level for r in reasons]), reasons)
            view.numbers += [
                (f"alignment to {reference}: {k}", v) for k, v in _alignment_numbers(alignment)
            ]
        views.append(view)
    consistency = None
    if len(calibration.sensors) >= 3:
        try:
            consistency = compare_compasses(calibrated, unit=unit)
        except ValueError:
            consistency = None  # too little turning for pairwise fits: the coverage says so
    if consistency is not None and consistency.outlier is not None:
        for view in views:
            if view.name == consistency.outlier:
                worst_pair = max(
                    (p for p in consistency.pairs if view.name in (p.first, p.second)),
                    key=lambda p: p.angle_degrees,
                )
                other = worst_pair.second if worst_pair.first == view.name else worst_pair.first
                reason = Reason(
                    FAIL,
                    "disagrees",
                    f"{view.name} disagrees with the other sensors: calibrated, it is turned "
                    f"{worst_pair.angle_degrees:.2f}° from {other} (scale ratio "
                    f"{worst_pair.scale_ratio:.4f}): the calibration no longer fits it.",
                    f"Check {view.name}'s mounting and wiring, or leave it out of the array.",
                )
                view.verdict = Verdict(FAIL, (reason, *view.verdict.reasons))
    return views, consistency


def _attitude(others: Any) -> NDArray[np.float64] | None:
    """Roll, pitch, yaw ``(N, 3)`` in radians from a table's columns, or None."""
    names = {name.lower(): name for name in getattr(others, "column_names", [])}
    if not all(column in names for column in ATTITUDE_COLUMNS):
        return None
    values = np.column_stack(
        [
            np.asarray(others.column(names[c]).to_numpy(zero_copy_only=False), float)
            for c in ATTITUDE_COLUMNS
        ]
    )
    return np.asarray(np.deg2rad(values), dtype=np.float64)


def heading_error_degrees(
    vectors: NDArray[np.float64], attitude: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The heading of the field less the recorded yaw, degrees ``(N,)``, less its circular mean.

    ``vectors`` ``(N, 3)`` are in the body frame x forward, y right, z down; ``attitude``
    ``(N, 3)`` is roll, pitch, yaw in radians. The heading is tilt-compensated with roll and
    pitch, as ArduPilot's ``Compass::calculate_heading`` (``libraries/AP_Compass/AP_Compass.cpp``)
    turns the body field into the earth frame by a roll-and-pitch-only rotation and takes
    ``atan2(-headY, headX)``; the mean removed stands for the declination.
    """
    roll, pitch, yaw = attitude[:, 0], attitude[:, 1], attitude[:, 2]
    x, y, z = vectors[:, 0], vectors[:, 1], vectors[:, 2]
    # Level the body vector: undo roll about x, then pitch about y (the FRD convention).
    y_level = y * np.cos(roll) - z * np.sin(roll)
    z_roll = y * np.sin(roll) + z * np.cos(roll)
    x_level = x * np.cos(pitch) + z_roll * np.sin(pitch)
    heading = np.arctan2(-y_level, x_level)
    error = np.angle(np.exp(1j * (heading - yaw)))
    mean = np.angle(np.nanmean(np.exp(1j * error)))
    return np.asarray(np.rad2deg(np.angle(np.exp(1j * (error - mean)))), dtype=np.float64)


def _figures_of(view: _View, rows: NDArray[np.int64], step: int, unit: str) -> dict[str, str]:
    unit = view.unit_label or unit
    x = rows.astype(np.float64)
    axes = ("x", "y", "z")
    figure3 = "".join(
        plots.line_svg(
            f"figure3-{view.name}-{when}",
            f"{view.name}: residual {when} calibration ({unit})",
            x,
            [(axis, values[rows, k]) for k, axis in enumerate(axes)],
            ylabel=unit,
        )
        for when, values in (("before", view.before), ("after", view.after))
    )
    lines = [("before", view.magnitude_before[rows]), ("after", view.magnitude_after[rows])]
    if isinstance(view.expected, np.ndarray):
        lines.append(("expected", view.expected[rows]))
    elif view.expected is not None:
        lines.append(("expected", np.full(rows.size, float(view.expected))))
    magnitude = plots.line_svg(
        f"magnitude-{view.name}",
        f"{view.name}: field magnitude ({unit})",
        x,
        lines,
        ylabel=unit,
        dashed=("expected",),
    )
    histograms = "".join(
        plots.histogram_svg(
            f"histogram-{view.name}-{axis}",
            f"{view.name}: residual {axis} ({unit}), all rows",
            [("before", view.before[:, k]), ("after", view.after[:, k])],
            xlabel=unit,
        )
        for k, axis in enumerate(axes)
    )
    return {"figure3": figure3, "magnitude": magnitude, "histograms": histograms}


_STYLE = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:980px;color:#222;padding:0 1em}
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #ccc;margin-top:1.6em}
.pass{background:#e6f4e6;border-left:6px solid #2ca02c}
.caveats{background:#fff6e0;border-left:6px solid #ff9f0e}
.fail{background:#fde8e8;border-left:6px solid #d62728}
.verdict{padding:.5em 1em;margin:.6em 0}.verdict .level{text-transform:uppercase}
.reason{margin:.2em 0}.action{color:#444;font-style:italic}
svg.plot{width:100%;height:auto;margin:.4em 0}svg .title{font-size:13px;font-weight:600}
svg .tick{font-size:11px;fill:#444}svg .label{font-size:11px;fill:#444}
svg .axes{fill:none;stroke:#888}svg .grid{stroke:#eee}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ddd;padding:.25em .6em;
font-family:ui-monospace,monospace;font-size:.85em;vertical-align:top;text-align:left}
tr.disagrees td{background:#fde8e8;font-weight:600}
#sphere{border:1px solid #ccc;cursor:grab;touch-action:none}
.note{color:#555;font-size:.9em}#errors{color:#b00}
"""

_SCRIPT = r"""
(function(){
var errors=document.getElementById('errors');
function report(text){errors.textContent+=text+'\n';}
window.onerror=function(message,source,line){report('error: '+message+' (line '+line+')');};
window.addEventListener('unhandledrejection',function(event){report('rejection: '+event.reason);});
var data=JSON.parse(document.getElementById('sphere-data').textContent);
var canvas=document.getElementById('sphere'),context=canvas.getContext('2d');
var choice=document.getElementById('sphere-sensor'),current=0;
var yaw=0.6,pitch=0.45;
function turn(v){var cy=Math.cos(yaw),sy=Math.sin(yaw),cp=Math.cos(pitch),sp=Math.sin(pitch);
var x=cy*v[0]-sy*v[1],y=sy*v[0]+cy*v[1],z=v[2];return[x,cp*y-sp*z,sp*y+cp*z];}
function cell(b,s){var nb=data.bands,ns=data.sectors,pts=[],k;
var z0=-1+2*b/nb,z1=-1+2*(b+1)/nb,l0=-Math.PI+2*Math.PI*s/ns,l1=l0+2*Math.PI/ns;
function at(z,l){var r=Math.sqrt(Math.max(0,1-z*z));return[r*Math.cos(l),r*Math.sin(l),z];}
for(k=0;k<=4;k++)pts.push(at(z0,l0+(l1-l0)*k/4));
for(k=4;k>=0;k--)pts.push(at(z1,l0+(l1-l0)*k/4));
return pts;}
function draw(){var w=canvas.width,h=canvas.height,r=0.42*Math.min(w,h),cx=w/2,cy=h/2;
var sensor=data.sensors[current];context.clearRect(0,0,w,h);
var faces=[],b,s,i;
for(b=0;b<data.bands;b++)for(s=0;s<data.sectors;s++){var pts=cell(b,s).map(turn);
var depth=pts.reduce(function(a,p){return a+p[1];},0)/pts.length;
faces.push({pts:pts,depth:depth,seen:sensor.hits[b*data.sectors+s]});}
faces.sort(function(a,c){return c.depth-a.depth;});
faces.forEach(function(f){context.beginPath();f.pts.forEach(function(p,k){
var px=cx+r*p[0],py=cy-r*p[2];if(k)context.lineTo(px,py);else context.moveTo(px,py);});
context.closePath();var front=f.depth<0;
context.fillStyle=f.seen?(front?'rgba(44,160,44,0.55)':'rgba(44,160,44,0.12)'):
(front?'rgba(214,39,40,0.45)':'rgba(214,39,40,0.08)');
context.fill();context.strokeStyle=front?'#666':'rgba(0,0,0,0.08)';context.stroke();});
context.fillStyle='#1f3f8f';
for(i=0;i<sensor.points.length;i++){var p=turn(sensor.points[i]);if(p[1]<0)
context.fillRect(cx+r*p[0]-1,cy-r*p[2]-1,2,2);}
var axes=[[[1,0,0],'+x'],[[0,1,0],'+y'],[[0,0,1],'+z']];context.font='13px sans-serif';
axes.forEach(function(a){var p=turn(a[0]);context.strokeStyle='#000';context.beginPath();
context.moveTo(cx,cy);context.lineTo(cx+1.2*r*p[0],cy-1.2*r*p[2]);context.stroke();
context.fillStyle='#000';context.fillText(a[1],cx+1.25*r*p[0],cy-1.25*r*p[2]);});
document.body.dataset.ready='1';}
var dragging=null;
canvas.addEventListener('pointerdown',function(e){dragging=[e.clientX,e.clientY];
canvas.setPointerCapture(e.pointerId);});
canvas.addEventListener('pointermove',function(e){if(!dragging)return;
yaw+=(e.clientX-dragging[0])*0.01;pitch+=(e.clientY-dragging[1])*0.01;
pitch=Math.max(-1.5,Math.min(1.5,pitch));dragging=[e.clientX,e.clientY];draw();});
canvas.addEventListener('pointerup',function(){dragging=null;});
if(choice)choice.addEventListener('change',function(){current=+choice.value;draw();});
draw();
})();
"""

_CLASSES = {PASS: "pass", FAIL: "fail"}


def _verdict_html(title: str, verdict: Verdict) -> str:
    rows = "".join(
        f'<div class="reason">{escape(r.level)} · <b>{escape(r.topic)}</b>: {escape(r.text)}'
        + (f' <span class="action">{escape(r.action)}</span>' if r.action else "")
        + "</div>"
        for r in verdict.reasons
    )
    kind = _CLASSES.get(verdict.level, "caveats")
    return (
        f'<div class="verdict {kind}" data-level="{escape(verdict.level)}">'
        f'<div>{escape(title)}: <b class="level">{escape(verdict.level)}</b></div>{rows}</div>'
    )


def _table(rows: list[tuple[str, str]]) -> str:
    body = "".join(f"<tr><th>{escape(k)}</th><td>{v}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _consistency_html(consistency: CompassConsistency) -> str:
    head = "<tr><th>pair</th><th>angle (°)</th><th>scale ratio</th><th>disagrees</th></tr>"
    rows = "".join(
        f'<tr class="{"disagrees" if p.disagrees else ""}"><td>{escape(p.first)} – '
        f"{escape(p.second)}</td><td>{p.angle_degrees:.3f} ± {p.angle_stderr_degrees:.2g}</td>"
        f"<td>{p.scale_ratio:.5f} ± {p.scale_stderr:.2g}</td><td>{'yes' if p.disagrees else ''}"
        "</td></tr>"
        for p in consistency.pairs
    )
    outlier = (
        f"<p>The sensor that disagrees: <b>{escape(consistency.outlier)}</b>.</p>"
        if consistency.outlier
        else "<p>Every pair agrees within the limits.</p>"
    )
    return f'<h3>Pairs of sensors</h3><table id="pairs">{head}{rows}</table>{outlier}'


def _readings(
    data: str | os.PathLike[str] | Mapping[str, ArrayLike],
    unit: str,
    read_options: dict[str, Any],
    calibration: Calibration,
) -> tuple[dict[str, NDArray[np.float64]], str, NDArray[np.float64] | None, str]:
    """The sensors' readings, their unit, an attitude if the data hold one, and a title.

    An alignment to an attitude's body frame gets its reference built again from the
    attitude's columns: the field it saw through them (:func:`_attitude_reference`).
    """
    if isinstance(data, Mapping):
        readings = {}
        attitude = None
        for name, values in data.items():
            array = np.asarray(values, dtype=np.float64)
            if name == "attitude":
                attitude = np.deg2rad(array)
                continue
            if array.ndim != 2 or array.shape[1] != 3:
                raise ValueError(f"data[{name!r}] must have shape (N, 3), not {array.shape}.")
            readings[name] = array
        return readings, unit, attitude, ""
    from magalign.io.recording import read_sensors

    recording = read_sensors(data, unit=unit, **read_options)
    data_unit = "counts" if recording.unit == "counts" else "nT"
    readings = recording.sensors
    if isinstance(calibration, Alignment) and calibration.reference_kind == "attitude":
        readings = {**readings, **_attitude_reference(data, calibration, read_options)}
    return readings, data_unit, _attitude(recording.others), Path(data).name


def _attitude_reference(
    data: str | os.PathLike[str], alignment: Alignment, read_options: dict[str, Any]
) -> dict[str, NDArray[np.float64]]:
    """``{reference_name: R(q)ᵀ m_E}``: an attitude's reference from its columns, in nT."""
    from magalign.attitude import field_in_body
    from magalign.io.recording import read_columns
    from magalign.units import scale_between

    name, field = alignment.reference_name, alignment.reference_field
    convention, frame = alignment.reference_convention, alignment.reference_frame
    if name is None or field is None or convention is None or frame is None:
        raise ValueError(
            "the calibration does not say how its attitude's reference was built (its columns, "
            "convention, frame and field): fit it again with this magalign."
        )
    columns = [column.strip() for column in name.split(",")]
    readers = ("skip_rows", "delimiter", "encoding", "log")
    options = {key: read_options[key] for key in readers if key in read_options}
    values = read_columns(data, columns, **options)
    # The field is in the calibration's unit; the readings are read in nT (or counts).
    scale = 1.0 if alignment.unit == "counts" else scale_between(alignment.unit, "nT")
    rows = np.all(np.isfinite(values), axis=1)
    seen = np.full((values.shape[0], 3), np.nan)
    seen[rows] = field_in_body(values[rows], field * scale, convention=convention, frame=frame)
    return {name: seen}


def _complete_rows(
    readings: dict[str, NDArray[np.float64]],
    attitude: NDArray[np.float64] | None,
    calibration: Calibration,
) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.float64] | None, int]:
    """The rows where every sensor the calibration uses has a value, and how many were not.

    A drone log's table holds a compass's missing samples as NaN; the calibrations refuse
    them, and ``fit`` skips such rows too.
    """
    if isinstance(calibration, ArrayCalibration):
        names = list(calibration.sensors)
    elif isinstance(calibration, Alignment):
        names = [calibration.reference_name or "", calibration.sensor_name or ""]
    else:
        names = [calibration.sensor_name or ""]
    present = [name for name in names if name in readings]
    if not present:
        return readings, attitude, 0
    keep = np.all([np.isfinite(readings[name]).all(axis=1) for name in present], axis=0)
    dropped = int(keep.size - np.count_nonzero(keep))
    if dropped == 0:
        return readings, attitude, 0
    kept = {name: values[keep] for name, values in readings.items()}
    return kept, None if attitude is None else attitude[keep], dropped


def build_html(
    data: str | os.PathLike[str] | Mapping[str, ArrayLike],
    calibration: Calibration,
    *,
    unit: str = "nT",
    title: str | None = None,
    **read_options: Any,
) -> tuple[str, list[_View], str]:
    """The page's HTML, the sensors' views and the overall verdict (see :func:`write_html`)."""
    readings, data_unit, attitude, source = _readings(data, unit, read_options, calibration)
    readings, attitude, dropped = _complete_rows(readings, attitude, calibration)
    consistency = None
    if isinstance(calibration, ArrayCalibration):
        views, consistency = _array_views(readings, calibration, data_unit)
    elif isinstance(calibration, Alignment):
        reference, sensor = calibration.reference_name, calibration.sensor_name
        for name in (reference, sensor):
            if name is None or name not in readings:
                raise ValueError(
                    f"the data hold no sensor {name!r} that the alignment names; give its "
                    f"columns with {option('columns')}."
                )
        views = [
            _alignment_view(
                str(sensor), readings[str(reference)], readings[str(sensor)], calibration, data_unit
            )
        ]
    elif isinstance(calibration, Intrinsic):
        name = calibration.sensor_name
        if name is None and len(readings) == 1:
            name = next(iter(readings))
        if name is None or name not in readings:
            raise ValueError(
                f"the data hold no sensor {name!r} that the calibration names; give its columns "
                f"with {option('columns')}."
            )
        views = [_intrinsic_view(name, readings[name], calibration, data_unit)]
    else:
        raise ValueError("calibration must be an Alignment, an Intrinsic or an ArrayCalibration.")
    overall = worst([view.verdict.level for view in views])
    count = min(len(view.before) for view in views)
    rows, step = plots.decimate(count)
    shown_unit = data_unit
    parts: dict[str, list[str]] = {"figure3": [], "magnitude": [], "histograms": []}
    verdicts, numbers, headings, sphere = [], [], [], []
    for view in views:
        for key, svg in _figures_of(view, rows, step, shown_unit).items():
            parts[key].append(svg)
        verdicts.append(_verdict_html(view.name, view.verdict))
        cover = view.cover
        gaps = f"{cover.gaps} of 100 regions unseen"
        if cover.motions:
            gaps += "; to fill them: " + "; ".join(cover.motions)
        numbers.append(
            f'<h3>{escape(view.name)}</h3><p class="coverage" data-gaps="{cover.gaps}">'
            f"{escape(gaps)}.</p>" + _table(view.numbers)
        )
        points = (
            view.directions[
                np.linspace(
                    0, len(view.directions) - 1, min(SPHERE_POINTS, len(view.directions))
                ).astype(int)
            ]
            if len(view.directions)
            else np.zeros((0, 3))
        )
        norms = np.linalg.norm(points, axis=1, keepdims=True)
        points = points / np.where(norms > 0, norms, 1.0)
        sphere.append(
            {
                "name": view.name,
                "hits": [int(h) for h in cover.hits],
                "points": np.round(points, 3).tolist(),
                "gaps": cover.gaps,
            }
        )
        if attitude is not None and view.raw is not None and view.calibrated is not None:
            before = heading_error_degrees(view.raw, attitude)
            after = heading_error_degrees(view.calibrated, attitude)
            rms = (float(np.sqrt(np.nanmean(before**2))), float(np.sqrt(np.nanmean(after**2))))
            headings.append(
                plots.line_svg(
                    f"heading-{view.name}",
                    f"{view.name}: heading error (°), RMS {rms[0]:.3g} before, {rms[1]:.3g} after",
                    rows.astype(np.float64),
                    [("before", before[rows]), ("after", after[rows])],
                    ylabel="degrees",
                )
            )
    pairs = "" if consistency is None else _consistency_html(consistency)
    options = "".join(
        f'<option value="{k}">{escape(s["name"])}</option>' for k, s in enumerate(sphere)
    )
    sphere_json = json.dumps(
        {"bands": COVERAGE_BANDS, "sectors": COVERAGE_SECTORS, "sensors": sphere},
        separators=(",", ":"),
    ).replace("</", "<\\/")
    heading_html = (
        '<section id="heading"><h2>Heading error</h2><p class="note">Tilt-compensated heading '
        "from the field against the recorded yaw, less its mean (the declination).</p>"
        + "".join(headings)
        + "</section>"
        if headings
        else ""
    )
    left_out = f" ({dropped} with a missing value left out)" if dropped else ""
    page_title = title or ("magalign report: " + source if source else "magalign report")
    html = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{escape(page_title)}</title><style>{_STYLE}</style></head>
<body>
<h1>{escape(page_title)}</h1>
<p class="note">magalign {escape(__version__)} · {count} rows · {len(views)} sensor(s) · plots show
{_every(step)} ({rows.size} of {count}); every statistic uses all rows{left_out}.</p>
<section id="verdict" data-level="{escape(overall)}"><h2>Verdict: {escape(overall)}</h2>
{"".join(verdicts)}</section>
<section><h2>Coverage of directions</h2>
<p class="note">The field's direction in the calibrated sensor's frame, on 100 equal-area regions:
green seen, red never seen. Drag to turn.</p>
<label>sensor <select id="sphere-sensor">{options}</select></label><br>
<canvas id="sphere" width="420" height="420"></canvas>
<script type="application/json" id="sphere-data">{sphere_json}</script></section>
<section id="figure3"><h2>Residual before and after</h2>{"".join(parts["figure3"])}</section>
<section id="magnitude"><h2>Field magnitude</h2>{"".join(parts["magnitude"])}</section>
<section id="histograms"><h2>Residual histograms</h2>{"".join(parts["histograms"])}</section>
{heading_html}
<section id="numbers"><h2>Numbers</h2>{"".join(numbers)}{pairs}</section>
<pre id="errors"></pre>
<script>{_SCRIPT}</script>
</body></html>
"""
    return html, views, overall


def write_html(
    path: str | os.PathLike[str],
    data: str | os.PathLike[str] | Mapping[str, ArrayLike],
    calibration: Calibration,
    *,
    unit: str = "nT",
    figures: str | os.PathLike[str] | None = None,
    force: bool = True,
    title: str | None = None,
    **read_options: Any,
) -> str:
    """Write one self-contained HTML report of ``calibration`` against ``data``.

    Parameters
    ----------
    path : str or os.PathLike
        The HTML file to write (atomically: a reader never sees half a page).
    data : str, os.PathLike or mapping of str to array_like
        A recording (CSV, Parquet, or a drone log: :func:`magalign.io.recording.read_sensors`),
        or readings ``(N, 3)`` by sensor name in ``unit``; the key ``"attitude"`` may hold roll,
        pitch, yaw ``(N, 3)`` in degrees (a file's ``roll``, ``pitch``, ``yaw`` columns serve).
    calibration : Alignment, Intrinsic or ArrayCalibration
        The calibration to show.
    unit : str, optional
        The unit of the sensor columns (or arrays), default ``"nT"``.
    figures : str or os.PathLike, optional
        A folder for the same figures as PNG (matplotlib), created if absent.
    force : bool, optional
        Replace an existing ``path`` (default True).
    title : str, optional
        The page's title (default: the data's file name).
    **read_options
        How a file is read (``skip_rows``, ``delimiter``, ``encoding``, ``columns``, ``log``).

    Returns
    -------
    str
        The overall verdict: ``"pass"``, ``"usable with caveats"`` or ``"fail"``.
    """
    html, views, overall = build_html(data, calibration, unit=unit, title=title, **read_options)
    write_text_atomically(path, html, replace=force)
    if figures is not None:
        write_figures(
            figures,
            views,
            "counts" if unit == "counts" else unit if isinstance(data, Mapping) else "nT",
            force=force,
        )
    return overall


def write_figures(
    folder: str | os.PathLike[str], views: list[_View], unit: str, *, force: bool = True
) -> list[Path]:
    """The page's figures as PNG in ``folder``: per sensor, residuals, magnitude, histograms.

    Each file is written atomically; with ``force`` False an existing one is refused.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target = Path(folder)
    target.mkdir(parents=True, exist_ok=True)
    written = []
    data_unit = unit
    for view in views:
        unit = view.unit_label or data_unit
        safe = _safe_name(view.name)
        rows, _ = plots.decimate(len(view.before), 4_000)
        figure, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
        for axis, (when, values) in zip(
            axes, (("before", view.before), ("after", view.after)), strict=True
        ):
            for k, name in enumerate("xyz"):
                axis.plot(rows, values[rows, k], lw=0.6, label=name)
            axis.set_ylabel(f"residual {when} ({unit})")
            axis.legend(loc="upper right")
        axes[-1].set_xlabel("sample")
        written.append(_save(figure, target / f"{safe}_figure3.png", plt, force))
        figure, axis = plt.subplots(figsize=(8, 3.5))
        axis.plot(rows, view.magnitude_before[rows], lw=0.6, label="before")
        axis.plot(rows, view.magnitude_after[rows], lw=0.6, label="after")
        if view.expected is not None:
            expected = (
                view.expected[rows]
                if isinstance(view.expected, np.ndarray)
                else np.full(rows.size, view.expected)
            )
            axis.plot(rows, expected, "k--", lw=0.8, label="expected")
        axis.set_xlabel("sample")
        axis.set_ylabel(f"magnitude ({unit})")
        axis.legend(loc="upper right")
        written.append(_save(figure, target / f"{safe}_magnitude.png", plt, force))
        figure, axes = plt.subplots(1, 3, figsize=(10, 3))
        for k, axis in enumerate(axes):
            for when, values in (("before", view.before), ("after", view.after)):
                column = values[:, k][np.isfinite(values[:, k])]
                axis.hist(column, bins=60, histtype="step", label=when)
            axis.set_xlabel(f"residual {'xyz'[k]} ({unit})")
        axes[0].legend()
        written.append(_save(figure, target / f"{safe}_histograms.png", plt, force))
    return written


RELATIVE_UNIT = "× field"
"""The plots' unit for a calibration to unit magnitude (no field given): fractions of the field."""

FIGURE_KINDS = ("figure3", "magnitude", "histograms")
"""The PNG figures written per sensor, ``NAME_KIND.png``."""


def _safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def figure_paths(folder: str | os.PathLike[str], sensors: list[str]) -> list[Path]:
    """The PNG files :func:`write_figures` writes into ``folder`` for these sensors."""
    return [
        Path(folder) / f"{_safe_name(name)}_{kind}.png" for name in sensors for kind in FIGURE_KINDS
    ]


def _save(figure: Any, path: Path, plt: Any, force: bool) -> Path:
    figure.tight_layout()
    try:
        with atomic_path(path, replace=force) as temporary:
            figure.savefig(temporary, dpi=110, format="png")
    finally:
        plt.close(figure)
    return path


_ = math


def _every(step: int) -> str:
    """``"every row"``, ``"every 2nd row"``, ``"every 3rd row"``, ``"every 11th row"``..."""
    if step <= 1:
        return "every row"
    tens = step % 100
    suffix = "th" if 11 <= tens <= 13 else {1: "st", 2: "nd", 3: "rd"}.get(step % 10, "th")
    return f"every {step}{suffix} row"
