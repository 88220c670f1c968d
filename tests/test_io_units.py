"""Field units by name: canonical spellings, aliases, factors, and counts without a scale."""

from __future__ import annotations

import re

import pytest

from magalign.units import UNITS, normalise_unit, scale_between


def test_units_table_is_nanotesla_per_unit():
    assert UNITS == {"nT": 1.0, "uT": 1e3, "mG": 100.0, "G": 1e5, "T": 1e9, "counts": None}


@pytest.mark.parametrize("name", list(UNITS))
def test_canonical_names_are_their_own_spelling(name):
    assert normalise_unit(name) == name


@pytest.mark.parametrize(
    ("spelling", "canonical"),
    [
        ("nt", "nT"),
        ("NT", "nT"),
        (" nT ", "nT"),
        ("UT", "uT"),
        ("\u00b5T", "uT"),  # micro sign
        ("\u03bcT", "uT"),  # Greek mu
        ("\u00b5t", "uT"),
        ("mg", "mG"),
        ("g", "G"),
        ("gauss", "G"),
        ("Gauss", "G"),
        ("t", "T"),
        ("Counts", "counts"),
        ("COUNTS", "counts"),
    ],
)
def test_other_spellings_are_accepted(spelling, canonical):
    assert normalise_unit(spelling) == canonical


@pytest.mark.parametrize("name", ["xyz", "mT", "nanotesla", "", "count", "n T"])
def test_unknown_unit_is_refused_with_the_list(name):
    message = f"Unknown unit {name!r}; expected one of nT, uT, mG, G, T, counts."
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        normalise_unit(name)


def test_a_unit_that_is_not_text_is_refused():
    with pytest.raises(ValueError, match="Unknown unit 5"):
        normalise_unit(5)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("source", "target", "factor"),
    [
        ("uT", "nT", 1e3),
        ("nT", "uT", 1e-3),
        ("G", "nT", 1e5),
        ("G", "mG", 1e3),
        ("mG", "nT", 100.0),
        ("T", "nT", 1e9),
        ("T", "uT", 1e6),
    ],
)
def test_scale_between_converts_values(source, target, factor):
    assert scale_between(source, target) == pytest.approx(factor, rel=1e-15)


@pytest.mark.parametrize("name", [*UNITS, "µT", "gauss"])
def test_scale_to_the_same_unit_is_exactly_one(name):
    assert scale_between(name, name) == 1.0


def test_scale_follows_the_stated_direction():
    # 50 uT is 50,000 nT: value_in_to = value_in_from * factor.
    assert 50.0 * scale_between("uT", "nT") == 50_000.0


@pytest.mark.parametrize(("source", "target"), [("counts", "nT"), ("uT", "counts")])
def test_counts_and_a_physical_unit_do_not_convert(source, target):
    physical = target if source == "counts" else source
    with pytest.raises(
        ValueError,
        match=(
            f"Cannot convert between '{source}' and '{target}': counts have no physical scale. "
            f"Fit again on data in {physical}, or declare the data as counts."
        ),
    ):
        scale_between(source, target)


def test_scale_between_refuses_an_unknown_unit():
    with pytest.raises(ValueError, match="Unknown unit 'furlong'"):
        scale_between("nT", "furlong")
