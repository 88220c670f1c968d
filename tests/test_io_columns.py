"""Sensor columns: the naming convention, explicit triplets, and the messages when they fail."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from magalign.errors import command_line_vocabulary
from magalign.io.columns import (
    find_sensors,
    list_columns,
    parse_sensor_option,
    sensor_columns,
)


@pytest.mark.parametrize(
    ("columns", "expected"),
    [
        (["mag_x", "mag_y", "mag_z"], {"mag": ("mag_x", "mag_y", "mag_z")}),
        (["mag.x", "mag.y", "mag.z"], {"mag": ("mag.x", "mag.y", "mag.z")}),
        (["magx", "magy", "magz"], {"mag": ("magx", "magy", "magz")}),
        (["mx", "my", "mz"], {"m": ("mx", "my", "mz")}),
        (["MAG_X", "MAG_Y", "MAG_Z"], {"MAG": ("MAG_X", "MAG_Y", "MAG_Z")}),
        (["Mag_X", "mag_y", "MAG_z"], {"Mag": ("Mag_X", "mag_y", "MAG_z")}),
        (["s1.X", "S1.y", "s1.Z"], {"s1": ("s1.X", "S1.y", "s1.Z")}),
    ],
)
def test_each_naming_convention_and_case(columns, expected):
    assert find_sensors(columns) == expected


def test_columns_in_any_order_and_other_columns_between():
    columns = ["time", "mz", "temp", "mx", "index", "my"]
    assert find_sensors(columns) == {"m": ("mx", "my", "mz")}


def test_sensors_come_in_the_order_of_their_x_columns():
    columns = ["b_y", "a_x", "b_z", "a_y", "c.x", "a_z", "b_x", "c.y", "c.z"]
    found = find_sensors(columns)
    assert list(found) == ["a", "c", "b"]
    assert found["b"] == ("b_x", "b_y", "b_z")


def test_many_sensors_with_the_three_conventions_together():
    columns = ["t", "s1_x", "s1_y", "s1_z", "s2.x", "s2.y", "s2.z", "s3x", "s3y", "s3z"]
    assert find_sensors(columns) == {
        "s1": ("s1_x", "s1_y", "s1_z"),
        "s2": ("s2.x", "s2.y", "s2.z"),
        "s3": ("s3x", "s3y", "s3z"),
    }


def test_a_separator_before_the_axis_is_always_the_separator():
    # "b1_x" is axis x of "b1" (underscore), never of a sensor "b1_" without separator.
    assert find_sensors(["b1_x", "b1_y", "b1_z"]) == {"b1": ("b1_x", "b1_y", "b1_z")}
    assert find_sensors(["b__x", "b__y", "b__z"]) == {"b_": ("b__x", "b__y", "b__z")}


@pytest.mark.parametrize(
    "columns",
    [
        ["mx", "my"],  # no z
        ["m_x", "my", "m.z"],  # mixed separators
        ["x", "y", "z"],  # no name
        ["index", "max", "temperature"],  # end in x but complete nothing
        ["_x", "_y", "_z"],  # separator but no name
        [],
    ],
)
def test_no_sensor_where_no_complete_triplet(columns):
    assert find_sensors(columns) == {}


def test_the_same_name_with_two_separators_is_ambiguous():
    columns = ["b1_x", "b1_y", "b1_z", "b1x", "b1y", "b1z"]
    with pytest.raises(
        ValueError,
        match=r"Two sets of columns name sensor 'b1': b1_x, b1_y, b1_z and b1x, b1y, b1z; "
        r"give the one you mean explicitly, e\.g\. columns=\{'b1': \('b1_x', 'b1_y', 'b1_z'\)\}\.",
    ):
        find_sensors(columns)
    # The command line names its flag instead (issue 8: library messages name parameters).
    with (
        command_line_vocabulary({"columns": "--columns"}),
        pytest.raises(ValueError, match=r"e\.g\. --columns b1=b1_x,b1_y,b1_z\."),
    ):
        find_sensors(columns)
    with pytest.raises(ValueError, match="Two sets of columns name sensor 'b1'"):
        sensor_columns(columns, "b1")


def test_names_that_differ_only_in_case_are_ambiguous():
    columns = ["Bx", "By", "Bz", "bx"]
    with pytest.raises(ValueError, match=r"Columns 'Bx' and 'bx' are both axis x of sensor 'B'"):
        find_sensors(columns)


def test_an_ambiguity_elsewhere_does_not_stop_asking_for_another_sensor():
    columns = ["a_x", "a_y", "a_z", "b1_x", "b1_y", "b1_z", "b1x", "b1y", "b1z"]
    assert sensor_columns(columns, "a") == ("a_x", "a_y", "a_z")
    with pytest.raises(ValueError, match=r"found sensors: a, b1 \(ambiguous\)"):
        sensor_columns(columns, "c")


def test_explicit_mapping_replaces_the_convention():
    columns = ["bx1", "by1", "bz1", "mx", "my", "mz"]
    found = find_sensors(columns, {"s1": ("bx1", "by1", "bz1")})
    assert found == {"s1": ("bx1", "by1", "bz1")}


def test_explicit_mapping_keeps_its_order_and_accepts_lists():
    columns = ["a", "b", "c", "d", "e", "f"]
    found = find_sensors(columns, {"two": ["d", "e", "f"], "one": ("a", "b", "c")})
    assert list(found) == ["two", "one"]
    assert found["two"] == ("d", "e", "f")


def test_explicit_columns_match_without_case_and_come_back_in_real_spelling():
    assert find_sensors(["BX", "by", "Bz"], {"s": ("bx", "BY", "bz")}) == {"s": ("BX", "by", "Bz")}


def test_explicit_exact_spelling_wins_over_other_cases():
    columns = ["bx", "BX", "by", "bz"]
    assert find_sensors(columns, {"s": ("BX", "by", "bz")}) == {"s": ("BX", "by", "bz")}
    with pytest.raises(ValueError, match="Column 'Bx' of sensor 's' is not in the data"):
        find_sensors(columns, {"s": ("Bx", "by", "bz")})


def test_explicit_column_that_does_not_exist_lists_the_columns():
    with pytest.raises(
        ValueError,
        match=r"^Column 'bq' of sensor 's1' is not in the data \(columns: bx, by, bz, t\)\.$",
    ):
        find_sensors(["bx", "by", "bz", "t"], {"s1": ("bx", "by", "bq")})


@pytest.mark.parametrize(
    ("sensors", "message"),
    [
        ({"s": ("bx", "by")}, r"Sensor 's' must be given three column names \(x, y, z\)"),
        ({"s": "bxbybz"}, r"Sensor 's' must be given three column names"),
        ({"s": ("bx", "by", "bx")}, r"Sensor 's' names a column twice: bx, by, bx\."),
        ({"": ("bx", "by", "bz")}, r"Sensor names must be non-empty strings, got ''\."),
        (
            {"s": ("bx", "by", "bz"), "r": ("bz", "t", "u")},
            r"Column 'bz' is given to both sensor 's' and sensor 'r'\.",
        ),
    ],
)
def test_malformed_explicit_mappings(sensors, message):
    with pytest.raises(ValueError, match=message):
        find_sensors(["bx", "by", "bz", "t", "u"], sensors)


def test_sensor_columns_finds_one_sensor_by_name_or_without_case():
    columns = ["Ref_x", "Ref_y", "Ref_z", "s_x", "s_y", "s_z"]
    assert sensor_columns(columns, "Ref") == ("Ref_x", "Ref_y", "Ref_z")
    assert sensor_columns(columns, "ref") == ("Ref_x", "Ref_y", "Ref_z")
    assert sensor_columns(columns, "S") == ("s_x", "s_y", "s_z")


def test_sensor_columns_with_an_explicit_mapping():
    columns = ["bx1", "by1", "bz1"]
    assert sensor_columns(columns, "s1", {"s1": ("bx1", "by1", "bz1")}) == ("bx1", "by1", "bz1")
    with pytest.raises(
        ValueError, match=r"No sensor 'foo' among the sensors given explicitly: s1\."
    ):
        sensor_columns(columns, "foo", {"s1": ("bx1", "by1", "bz1")})


def test_unknown_sensor_lists_the_sensors_and_columns_found():
    columns = ["a_x", "a_y", "a_z", "b_x", "b_y", "b_z", "t"]
    with pytest.raises(
        ValueError,
        match=r"^No sensor 'foo' in the data; found sensors: a, b "
        r"\(columns: a_x, a_y, a_z, b_x, b_y, b_z, t\)\.$",
    ):
        sensor_columns(columns, "foo")


def test_no_sensor_at_all_explains_the_convention_and_explicit_columns():
    with pytest.raises(
        ValueError,
        match=r"No sensor 'foo' in the data: no columns are named NAME_x, NAME_y, NAME_z "
        r"\(or NAME\.x, \.\.\. or NAMEx, \.\.\.\) \(columns: bx1, bx2, t\)\. Name the columns so, "
        r"or give them explicitly, e\.g\. columns=\{'foo': \('bx', 'by', 'bz'\)\}\.",
    ):
        sensor_columns(["bx1", "bx2", "t"], "foo")
    with (
        command_line_vocabulary({"columns": "--columns"}),
        pytest.raises(ValueError, match=r"explicitly, e\.g\. --columns foo=bx,by,bz\.$"),
    ):
        sensor_columns(["bx1", "bx2", "t"], "foo")


def test_an_incomplete_triplet_is_pointed_out():
    with pytest.raises(
        ValueError,
        match=r"Columns acc_x, acc_y look like sensor 'acc', but its z column is missing",
    ):
        sensor_columns(["acc_x", "acc_y", "t"], "acc")
    with pytest.raises(ValueError, match=r"but its z column is missing"):
        sensor_columns(["acc_x", "acc_y", "m_x", "m_y", "m_z"], "acc")


def test_long_column_lists_are_cut_short_in_messages():
    columns = [f"c{index}" for index in range(30)]
    assert list_columns(columns) == ", ".join(columns[:12]) + ", ... (18 more)"
    assert list_columns([]) == "none"
    with pytest.raises(ValueError, match=r"c11, \.\.\. \(18 more\)"):
        sensor_columns(columns, "m")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("s1=bx1,by1,bz1", ("s1", ("bx1", "by1", "bz1"))),
        (" s1 = bx1 , by1 , bz1 ", ("s1", ("bx1", "by1", "bz1"))),
        ("ref=Mag X,Mag Y,Mag Z", ("ref", ("Mag X", "Mag Y", "Mag Z"))),
    ],
)
def test_parse_sensor_option(text, expected):
    assert parse_sensor_option(text) == expected


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("s1", r"Sensor 's1' gives no columns: expected NAME=X,Y,Z, e\.g\. s1=bx1,by1,bz1\."),
        ("=bx,by,bz", r"Sensor '=bx,by,bz' has no name before '='"),
        ("s1=bx,by", r"Sensor 's1=bx,by' must give three column names \(x, y, z\), got 2"),
        ("s1=bx,by,bz,bw", r"must give three column names \(x, y, z\), got 4"),
        ("s1=bx,,bz", r"must give three column names"),
        ("s1=", r"must give three column names \(x, y, z\), got 1"),
    ],
)
def test_parse_sensor_option_errors(text, message):
    with pytest.raises(ValueError, match=message):
        parse_sensor_option(text)


_names = st.text(alphabet="abcdefghijklmnopqrstuvw0123456789", min_size=1, max_size=6)


@given(
    names=st.lists(_names, min_size=1, max_size=5, unique_by=str.casefold),
    separators=st.lists(st.sampled_from(["_", ".", ""]), min_size=5, max_size=5),
    upper=st.lists(st.booleans(), min_size=15, max_size=15),
)
def test_convention_finds_every_sensor_written_in_it(names, separators, upper):
    columns, expected = [], {}
    for index, name in enumerate(names):
        triplet = []
        for axis_index, axis in enumerate("xyz"):
            letter = axis.upper() if upper[3 * index + axis_index] else axis
            triplet.append(f"{name}{separators[index]}{letter}")
        columns.extend(triplet)
        expected[name] = tuple(triplet)
    assert find_sensors(columns) == expected
