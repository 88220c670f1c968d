"""Parameter files the ground stations load: ArduPilot's ``.parm``, QGroundControl's ``.params``.

ArduPilot (``.parm``, ``.param``), one ``NAME,VALUE`` a line, whole-line comments starting with
``#`` in the first column. This is the form both loaders accept:

- Mission Planner, ``ParamFile.loadParamFile`` (``ExtLibs/Utilities/ParamFile.cs``): skips a
  line that starts with ``#``, splits the others on space, comma and tab, takes lines of
  exactly two items, parses the value with ``double.Parse`` (invariant culture). A comment
  after a value would make more than two items and the line would be dropped silently, so
  comments here are whole lines only.
- MAVProxy's ``param load`` (pymavlink ``mavparm.MAVParmDict.load``): drops what follows a
  ``#``, replaces commas by spaces, takes lines of exactly two words, parses the value with
  ``float`` (or hexadecimal after ``0x``).

PX4 (QGroundControl ``.params``): ``#`` comment lines, then one tab-separated line a parameter,
``VEHICLE_ID  COMPONENT_ID  NAME  VALUE  TYPE``, TYPE a ``MAV_PARAM_TYPE`` (6 INT32, 9 REAL32).
QGroundControl's ``ParameterManager::readParametersFromStream`` skips lines that start with
``#``, takes lines of exactly five tab-separated fields, refuses the file if the vehicle id is
not the connected vehicle's, and skips (listing them) parameters that do not exist on the
vehicle or whose type differs from the vehicle's. So the types must be PX4's own:
:func:`px4_type` gives them for the magnetometer parameters.

Values are written as the shortest decimal that reads back to the same single-precision float
(the firmwares store ``float``; MAVLink carries every value as one), without an exponent, which
both ``double.Parse`` and ``float`` read.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from magalign._atomic import check_outputs, write_text_atomically
from magalign.autopilots.rotations import _firmware_name

__all__ = [
    "INT32_PARAMETERS",
    "MAV_PARAM_TYPE",
    "format_value",
    "px4_type",
    "read_parameters",
    "write_parameters",
]

PathLike = str | os.PathLike[str]

MAV_PARAM_TYPE = {"INT32": 6, "REAL32": 9}
"""The ``MAV_PARAM_TYPE`` numbers of the two types the magnetometer parameters have."""

INT32_PARAMETERS = re.compile(
    r"CAL_MAG\d_(ID|ROT|PRIO)|CAL_MAG_(COMP_TYP|SIDES)|SENS_BOARD_ROT|SENS_MAG_\w+"
)
"""PX4's int32 parameters among those magalign writes (``PARAM_DEFINE_INT32`` in
``sensor_params_mag*.c`` and the ``int32``/``enum``/``boolean`` entries of
``sensor_params_mag.yaml``; ``SENS_MAG_RATE``, a float, is the exception, below)."""

_PX4_FLOATS = {"SENS_MAG_RATE"}

# Both firmwares' parameter names: at most 16 characters (MAVLink param_id), letters, digits
# and underscores.
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,15}")
_FLOAT32_MAX = float(np.finfo(np.float32).max)


def px4_type(name: str) -> str:
    """PX4's type of the parameter ``name``: ``"INT32"`` or ``"REAL32"``.

    Parameters
    ----------
    name : str
        A parameter name, e.g. ``"CAL_MAG0_ROT"``.

    Returns
    -------
    str
        ``"INT32"`` for the integer parameters of :data:`INT32_PARAMETERS`, else ``"REAL32"``.
    """
    if name in _PX4_FLOATS:
        return "REAL32"
    return "INT32" if INT32_PARAMETERS.fullmatch(name) else "REAL32"


def format_value(value: float, kind: str = "REAL32") -> str:
    """A value as the shortest decimal that reads back to the same float32, without exponent.

    Parameters
    ----------
    value : float
        Finite, within float32's range.
    kind : str, optional
        ``"REAL32"`` (default) or ``"INT32"`` (a whole number, written without a point).

    Returns
    -------
    str
    """
    number = float(value)
    if not math.isfinite(number) or abs(number) > _FLOAT32_MAX:
        raise ValueError(f"A parameter value must be a finite float32; got {value!r}.")
    if kind == "INT32":
        if number != int(number) or not -(2**31) <= number < 2**31:
            raise ValueError(f"An INT32 parameter must be a whole number; got {value!r}.")
        return str(int(number))
    text = np.format_float_positional(np.float32(number), unique=True, trim="-")
    return "0" if text in ("-0", "0") else text


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(
            f"Parameter name {name!r} is not a firmware parameter name (1-16 letters, digits "
            "or underscores, starting with a letter)."
        )
    return name


def _kind(name: str, firmware: str, types: Mapping[str, str] | None) -> str:
    if types is not None and name in types:
        kind = str(types[name]).upper()
        aliases = {"FLOAT": "REAL32", "REAL32": "REAL32", "INT32": "INT32", "INT": "INT32"}
        if kind not in aliases:
            raise ValueError(f"The type {types[name]!r} given for {name} is not INT32 or REAL32.")
        return aliases[kind]
    return px4_type(name) if firmware == "px4" else "REAL32"


def _comment_lines(comments: Sequence[str]) -> list[str]:
    lines: list[str] = []
    for comment in comments:
        for line in str(comment).splitlines() or [""]:
            lines.append(f"# {line}".rstrip())
    return lines


def write_parameters(
    path: PathLike,
    parameters: Mapping[str, float],
    *,
    firmware: str,
    comments: Sequence[str] = (),
    types: Mapping[str, str] | None = None,
    force: bool = False,
    vehicle_id: int = 1,
    component_id: int = 1,
) -> None:
    """Write a parameter file the firmware's ground stations load.

    Parameters
    ----------
    path : str or os.PathLike
        The output. Written atomically (:mod:`magalign._atomic`): complete or not at all.
    parameters : mapping of str to float
        Values by name, written in the mapping's order.
    firmware : str
        ``"ardupilot"``: a ``.parm`` of ``NAME,VALUE`` lines. ``"px4"``: a QGroundControl
        ``.params`` of tab-separated lines.
    comments : sequence of str, optional
        Lines written as ``#`` comments at the top.
    types : mapping of str to str, optional
        ``"INT32"`` or ``"REAL32"`` by name, where :func:`px4_type`'s would be wrong (PX4), or
        to check that a value is whole (either firmware).
    force : bool, optional
        Replace an existing file (default: refuse).
    vehicle_id, component_id : int, optional
        The MAVLink system and component ids of a ``.params`` (default 1 and 1: the usual
        autopilot; QGroundControl refuses a file saved for another system id).

    Raises
    ------
    ValueError
        For an output that exists (without ``force``), a name that is not a parameter name, a
        value that is not a finite float32 (or not whole for an INT32), or a failed write.
    """
    name = _firmware_name(firmware)
    check_outputs([path], force=force)
    lines = _comment_lines(comments)
    if name == "px4":
        header = [f"# Onboard parameters for Vehicle {int(vehicle_id)}", "#"]
        lines = [*header, *lines, *(["#"] if lines else []),
                 "# Vehicle-Id Component-Id Name Value Type"]  # fmt: skip
    for key, value in parameters.items():
        _check_name(key)
        kind = _kind(key, name, types)
        try:
            text = format_value(value, kind)
        except ValueError as error:
            raise ValueError(f"{key}: {error}") from None
        number = float(value)
        whole = number == int(number) and abs(number) < 2**32
        if kind == "REAL32" and whole and float(np.float32(number)) != number:
            # A whole number below 2**32 (a device id) that float32 cannot hold would change.
            raise ValueError(
                f"{key} = {value!r} is a whole number a float32 parameter cannot hold exactly."
            )
        if name == "ardupilot":
            lines.append(f"{key},{text}")
        else:
            lines.append(
                f"{int(vehicle_id)}\t{int(component_id)}\t{key}\t{text}\t{MAV_PARAM_TYPE[kind]}"
            )
    write_text_atomically(path, "\n".join(lines) + "\n", replace=force)


def _location(path: PathLike, number: int) -> str:
    return f"{os.fspath(path)!r}, line {number}"


def _number(text: str, path: PathLike, number: int, name: str) -> float:
    try:
        value = int(text[2:], 16) if text.lower().startswith("0x") else float(text)
    except ValueError:
        raise ValueError(
            f"{_location(path, number)}: the value of {name}, {text!r}, is not a number."
        ) from None
    if not math.isfinite(value):
        raise ValueError(f"{_location(path, number)}: the value of {name} is not finite.")
    return float(value)


def read_parameters(path: PathLike) -> dict[str, float]:
    """Read a ``.parm``/``.param`` (ArduPilot) or ``.params`` (QGroundControl) file.

    The format is found from the content: a file whose data lines have five tab-separated
    fields is a ``.params``, any other one of ``NAME,VALUE`` (or ``NAME VALUE``) lines. Blank
    lines and ``#`` comments are skipped (in a ``.parm`` also after a value, as MAVProxy does).

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    dict of str to float
        Values by name, in the file's order.

    Raises
    ------
    ValueError
        In one line with the line number: a line of neither form, a value that is not a
        number, a name given twice with different values, or an unreadable file.
    """
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as error:
        cause = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
        raise ValueError(f"Cannot read parameter file {os.fspath(path)!r}: {cause}.") from None
    rows = [
        (number, line.strip("\r\n"))
        for number, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    qgc = bool(rows) and all(len(line.split("\t")) == 5 for _, line in rows)
    values: dict[str, float] = {}
    for number, line in rows:
        if qgc:
            fields = [field.strip() for field in line.split("\t")]
            key, raw_value = fields[2], fields[3]
        else:
            content = line.split("#", 1)[0].replace(",", " ").split()
            if len(content) != 2:
                raise ValueError(
                    f"{_location(path, number)}: expected NAME,VALUE (or a QGroundControl "
                    f"line of 5 tab-separated fields); got {line.strip()[:80]!r}."
                )
            key, raw_value = content
        if not _NAME.fullmatch(key):
            raise ValueError(f"{_location(path, number)}: {key[:40]!r} is not a parameter name.")
        value = _number(raw_value, path, number, key)
        if key in values and values[key] != value:
            raise ValueError(
                f"{_location(path, number)}: {key} is given again with another value "
                f"({values[key]:g}, then {value:g}); keep one."
            )
        values[key] = value
    return values
