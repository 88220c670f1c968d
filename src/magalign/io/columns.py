"""Which columns of a table hold which sensor: the naming convention, or an explicit mapping.

The convention
--------------
A sensor ``NAME`` is three columns, one per axis, spelt in one of three ways:

- ``NAME_x, NAME_y, NAME_z`` (underscore),
- ``NAME.x, NAME.y, NAME.z`` (dot),
- ``NAMEx, NAMEy, NAMEz`` (nothing between name and axis).

Rules, in the order they apply:

1. Column names are compared without regard to case (``MAG_X``, ``mag_y``, ``Mag_Z`` are one
   sensor). The triplets returned use the columns' real spellings, and a sensor's name is
   spelt as in its x column.
2. A column is read as ``NAME`` + separator + axis, taking the separator to be ``_`` or ``.``
   whenever the character before the axis letter is one: ``b1_x`` is axis x of sensor ``b1``
   with the underscore spelling, never of a sensor ``b1_`` with no separator. ``NAME`` is not
   empty, so bare ``x, y, z`` columns are no sensor (name them, or give them explicitly).
3. A sensor needs all three columns, with the same name and the same separator: ``mx, my, mz``
   is sensor ``m``; ``m_x, my, m.z`` is no sensor. Columns that end in x, y or z but complete
   no triplet (``index``, ``max``) are other columns, not errors.
4. Two sensors may not share a name: where a table has both ``b1_x, b1_y, b1_z`` and
   ``b1x, b1y, b1z``, or both ``Bx`` and ``bx``, the name ``b1`` (or ``B``) is ambiguous and
   refused, with a message that asks for the columns to be given explicitly; guessing which
   one was meant could silently fit the wrong data. Listing every sensor
   (:func:`find_sensors`) then fails; asking for another sensor by name
   (:func:`sensor_columns`) does not.
5. Sensors come in the order of their x columns in the table.

Explicit columns
----------------
A mapping ``{"s1": ("bx1", "by1", "bz1")}`` (on the command line ``--columns s1=bx1,by1,bz1``,
read by :func:`parse_sensor_option`) replaces the convention: exactly the sensors it names,
in its order. Each column must exist (its exact spelling, or else the one column that matches
without regard to case), appear once in its triplet and belong to one sensor only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from magalign.errors import option

__all__ = ["CONVENTION", "find_sensors", "list_columns", "parse_sensor_option", "sensor_columns"]

AXES = ("x", "y", "z")
CONVENTION = "NAME_x, NAME_y, NAME_z (or NAME.x, ... or NAMEx, ...)"
"""The naming convention in one line, for messages."""

# Column names listed in a message before it says how many more there are: enough to recognise
# a file, short enough for one line on a terminal.
_LISTED_COLUMNS = 12
# Characters of a column name shown in a message (a name of megabytes is cut).
_NAME_CHARACTERS = 60
# Delimiters that, inside a column name, suggest the file was split at the wrong one.
_OTHER_DELIMITERS = (";", "\t", "|", ",")

Triplet = tuple[str, str, str]


def find_sensors(
    column_names: Sequence[str], sensors: Mapping[str, Sequence[str]] | None = None
) -> dict[str, Triplet]:
    """The sensors of a table and their x, y, z columns.

    Parameters
    ----------
    column_names : sequence of str
        The table's column names, in order.
    sensors : mapping of str to three str, optional
        Explicit triplets, ``{"s1": ("bx1", "by1", "bz1")}``; they replace the naming
        convention of the module docstring.

    Returns
    -------
    dict of str to (str, str, str)
        Sensor name to its x, y, z column names (real spellings), in the order of the x columns
        (or of ``sensors``). Empty where no columns follow the convention.

    Raises
    ------
    ValueError
        For an explicit column that does not exist, a malformed triplet or a column given to two
        sensors; or for any sensor name that the convention finds twice (rule 4).
    """
    if sensors is not None:
        return _explicit(column_names, sensors)
    found = _discover(column_names)
    if found.ambiguous:
        raise ValueError(next(iter(found.ambiguous.values())))
    return found.sensors


def sensor_columns(
    column_names: Sequence[str], name: str, sensors: Mapping[str, Sequence[str]] | None = None
) -> Triplet:
    """The x, y, z columns of one sensor.

    Unlike :func:`find_sensors`, an ambiguity elsewhere in the table (rule 4) does not matter
    here unless it concerns ``name``.

    Parameters
    ----------
    column_names : sequence of str
        The table's column names, in order.
    name : str
        The sensor's name, matched exactly or else without regard to case.
    sensors : mapping of str to three str, optional
        Explicit triplets, as for :func:`find_sensors`.

    Returns
    -------
    (str, str, str)
        The sensor's x, y, z column names.

    Raises
    ------
    ValueError
        Where there is no such sensor, or it is ambiguous; the message lists the sensors and
        columns found, or, if there are none, the naming convention and how to give the columns
        explicitly.
    """
    if sensors is not None:
        explicit = _explicit(column_names, sensors)
        match = _lookup(explicit, name)
        if match is None:
            raise ValueError(
                f"No sensor {name!r} among the sensors given explicitly: {', '.join(explicit)}."
            )
        return explicit[match]
    found = _discover(column_names)
    if name.casefold() in found.ambiguous:
        raise ValueError(found.ambiguous[name.casefold()])
    match = _lookup(found.sensors, name)
    if match is not None:
        return found.sensors[match]
    hint = ""
    incomplete = found.partial.get(name.casefold())
    if incomplete:
        missing = " and ".join(axis for axis in AXES if axis not in incomplete)
        hint = (
            f" Columns {', '.join(incomplete.values())} look like sensor {name!r}, "
            f"but its {missing} column is missing."
        )
    columns = list_columns(column_names)
    if found.sensors or found.ambiguous:
        names = [*found.sensors, *(f"{other} (ambiguous)" for other in found.ambiguous)]
        raise ValueError(
            f"No sensor {name!r} in the data; found sensors: {', '.join(names)} "
            f"(columns: {columns}).{hint}"
        )
    raise ValueError(
        f"No sensor {name!r} in the data: no columns are named {CONVENTION} (columns: "
        f"{columns}).{hint}{_delimiter_hint(column_names)} Name the columns so, or give them "
        f"explicitly, e.g. {_columns_option(name, ('bx', 'by', 'bz'))}."
    )


def _delimiter_hint(column_names: Sequence[str]) -> str:
    """A hint where the column names hold a delimiter: the file was split at another one."""
    for candidate in _OTHER_DELIMITERS:
        if any(candidate in column for column in column_names):
            shown = "tab" if candidate == "\t" else repr(candidate)
            flag = "tab" if candidate == "\t" else f"'{candidate}'"
            given = option("delimiter", repr(candidate), flag_value=flag)
            return (
                f" The column names hold {shown}: if the fields are separated by it, say so "
                f"({given})."
            )
    return ""


def _columns_option(name: str, triplet: Sequence[str]) -> str:
    """The explicit columns of a sensor as the caller writes them (the ``columns`` option)."""
    return option(
        "columns",
        repr({name: tuple(triplet)}),
        flag_value=f"{name}={','.join(triplet)}",
    )


def parse_sensor_option(text: str) -> tuple[str, Triplet]:
    """Read the command-line form ``NAME=X,Y,Z`` of an explicit sensor.

    Parameters
    ----------
    text : str
        E.g. ``"s1=bx1,by1,bz1"``. Spaces around the name and the column names are ignored.

    Returns
    -------
    (str, (str, str, str))
        The sensor name and its x, y, z column names.

    Raises
    ------
    ValueError
        Where ``text`` is not a name, ``=`` and three non-empty comma-separated column names.
    """
    form = "expected NAME=X,Y,Z, e.g. s1=bx1,by1,bz1"
    name, equals, columns = text.partition("=")
    name = name.strip()
    if not equals:
        raise ValueError(f"Sensor {text!r} gives no columns: {form}.")
    if not name:
        raise ValueError(f"Sensor {text!r} has no name before '=': {form}.")
    parts = tuple(part.strip() for part in columns.split(","))
    if len(parts) != 3 or not all(parts):
        raise ValueError(
            f"Sensor {text!r} must give three column names (x, y, z), got {len(parts)}: {form}."
        )
    return name, (parts[0], parts[1], parts[2])


def _parse(column: str) -> tuple[str, str, str] | None:
    """``(name, separator, axis)`` of a column named by the convention, else ``None``."""
    axis = column[-1:].casefold()
    if axis not in AXES:
        return None
    stem = column[:-1]
    # Rule 2: a separator character before the axis is always the separator.
    separator = stem[-1:] if stem[-1:] in ("_", ".") else ""
    name = stem[: len(stem) - len(separator)]
    if not name:
        return None
    return name, separator, axis


@dataclass
class _Discovery:
    """What the convention finds in a list of column names."""

    sensors: dict[str, Triplet] = field(default_factory=dict)
    # Folded name -> the message refusing it (rule 4).
    ambiguous: dict[str, str] = field(default_factory=dict)
    # Folded name -> axis -> column, for groups that lack an axis (for messages only).
    partial: dict[str, dict[str, str]] = field(default_factory=dict)


def _discover(column_names: Sequence[str]) -> _Discovery:
    """Apply the naming convention of the module docstring."""
    # (folded name, separator) -> axis -> [(position, column), ...]
    groups: dict[tuple[str, str], dict[str, list[tuple[int, str]]]] = {}
    for position, column in enumerate(column_names):
        parsed = _parse(column)
        if parsed is not None:
            name, separator, axis = parsed
            group = groups.setdefault((name.casefold(), separator), {})
            group.setdefault(axis, []).append((position, column))
    result = _Discovery()
    complete: dict[str, list[tuple[int, str, Triplet]]] = {}
    for (folded, separator), group in groups.items():
        if set(group) != set(AXES):
            result.partial.setdefault(folded, {axis: group[axis][0][1] for axis in sorted(group)})
            continue
        for axis in AXES:
            if len(group[axis]) > 1:
                doubled = " and ".join(repr(column) for _, column in group[axis])
                name = group["x"][0][1][: -1 - len(separator)]
                result.ambiguous[folded] = (
                    f"Columns {doubled} are both axis {axis} of sensor {name!r} (names are "
                    f"compared without regard to case); give the sensor's columns explicitly, "
                    f"e.g. {_columns_option(name, ('X', 'Y', 'Z'))}."
                )
        position, x_column = group["x"][0]
        triplet = (x_column, group["y"][0][1], group["z"][0][1])
        complete.setdefault(folded, []).append((position, x_column[: -1 - len(separator)], triplet))
    for folded, candidates in complete.items():
        if folded in result.ambiguous:
            continue
        if len(candidates) > 1:
            sets = " and ".join(", ".join(triplet) for _, _, triplet in candidates)
            name = candidates[0][1]
            result.ambiguous[folded] = (
                f"Two sets of columns name sensor {name!r}: {sets}; give the one you mean "
                f"explicitly, e.g. {_columns_option(name, candidates[0][2])}."
            )
            continue
        _, name, triplet = candidates[0]
        result.sensors[name] = triplet
    # Rule 5: the order of the x columns.
    order = {name: complete[name.casefold()][0][0] for name in result.sensors}
    result.sensors = dict(sorted(result.sensors.items(), key=lambda item: order[item[0]]))
    return result


def _lookup(sensors: Mapping[str, Triplet], name: str) -> str | None:
    """The key of ``sensors`` that is ``name``, exactly or else alone without regard to case."""
    if name in sensors:
        return name
    folded = [sensor for sensor in sensors if sensor.casefold() == name.casefold()]
    return folded[0] if len(folded) == 1 else None


def _explicit(
    column_names: Sequence[str], sensors: Mapping[str, Sequence[str]]
) -> dict[str, Triplet]:
    """Check explicit triplets against the table and return them in real spellings."""
    exact = set(column_names)
    folded: dict[str, list[str]] = {}
    for column in column_names:
        folded.setdefault(column.casefold(), []).append(column)
    result: dict[str, Triplet] = {}
    claimed: dict[str, str] = {}
    for name, columns in sensors.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"Sensor names must be non-empty strings, got {name!r}.")
        if isinstance(columns, str) or len(columns) != 3:
            raise ValueError(
                f"Sensor {name!r} must be given three column names (x, y, z), got {columns!r}."
            )
        real = []
        for column in columns:
            if column in exact:
                real.append(column)
                continue
            matches = folded.get(str(column).casefold(), [])
            if len(matches) != 1:
                raise ValueError(
                    f"Column {column!r} of sensor {name!r} is not in the data "
                    f"(columns: {list_columns(column_names)})."
                )
            real.append(matches[0])
        if len(set(real)) != 3:
            raise ValueError(f"Sensor {name!r} names a column twice: {', '.join(real)}.")
        for column in real:
            if column in claimed:
                raise ValueError(
                    f"Column {column!r} is given to both sensor {claimed[column]!r} "
                    f"and sensor {name!r}."
                )
            claimed[column] = name
        result[name] = (real[0], real[1], real[2])
    return result


def list_columns(column_names: Sequence[str]) -> str:
    """Column names for a one-line message: the first few, and how many more there are."""
    names = [
        name if len(name) <= _NAME_CHARACTERS else name[:_NAME_CHARACTERS] + "..."
        for name in column_names
    ]
    if not names:
        return "none"
    shown = ", ".join(names[:_LISTED_COLUMNS])
    more = len(names) - _LISTED_COLUMNS
    return f"{shown}, ... ({more} more)" if more > 0 else shown


def convention_columns(readings: Mapping[str, Any]) -> dict[str, Any]:
    """The columns ``NAME_x, NAME_y, NAME_z`` of each sensor's ``(N, 3)`` readings, in order.

    The inverse of :func:`find_sensors` for the first spelling of the convention: a table
    written with these columns is found again by name.
    """
    columns: dict[str, Any] = {}
    for name, values in readings.items():
        for index, axis in enumerate("xyz"):
            columns[f"{name}_{axis}"] = values[:, index]
    return columns
