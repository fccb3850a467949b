import math

import pytest

from lom import snvt
from lom.errors import Invalid


def test_catalogue_has_what_the_demo_uses_with_their_numbers():
    numbers = {
        name: snvt.lookup(name).number
        for name in (
            "SNVT_angle_deg",
            "SNVT_switch",
            "SNVT_count",
            "SNVT_lev_percent",
            "SNVT_temp_p",
        )
    }
    assert numbers == {
        "SNVT_angle_deg": 104,
        "SNVT_switch": 95,
        "SNVT_count": 8,
        "SNVT_lev_percent": 81,
        "SNVT_temp_p": 105,
    }


def test_numbers_are_unique():
    assert len(snvt.BY_NUMBER) == len(snvt.CATALOGUE)


@pytest.mark.parametrize(
    ("name", "value", "stored"),
    [
        ("SNVT_angle_deg", 12.345, 12.34),
        ("SNVT_angle_deg", -359.98, -359.98),
        ("SNVT_count", 7.4, 7),
        ("SNVT_lev_percent", 50.0021, 50.0),
        ("SNVT_temp_p", 21.555, 21.56),
        ("SNVT_switch", {"value": 50.3, "state": 1}, {"value": 50.5, "state": 1}),
        ("SNVT_occupancy", "OC_BYPASS", "OC_BYPASS"),
        ("SNVT_str_asc", "hello", "hello"),
    ],
)
def test_values_are_quantised_to_the_resolution(name, value, stored):
    assert snvt.lookup(name).coerce(value) == stored


@pytest.mark.parametrize(
    ("name", "value", "loc"),
    [
        ("SNVT_angle_deg", 360.02, ("value",)),
        ("SNVT_angle_deg", "ten", ("value",)),
        ("SNVT_angle_deg", True, ("value",)),
        ("SNVT_angle_deg", math.nan, ("value",)),
        ("SNVT_count", -1, ("value",)),
        ("SNVT_count", 65536, ("value",)),
        ("SNVT_temp_p", -300, ("value",)),
        ("SNVT_switch", 50, ("value",)),
        ("SNVT_switch", {"value": 50}, ("value", "state")),
        ("SNVT_switch", {"value": 101, "state": 1}, ("value", "value")),
        ("SNVT_switch", {"value": 1, "state": 2}, ("value", "state")),
        ("SNVT_switch", {"value": 1, "state": 1, "x": 0}, ("value", "x")),
        ("SNVT_occupancy", "OC_MAYBE", ("value",)),
        ("SNVT_str_asc", "x" * 31, ("value",)),
    ],
)
def test_bad_values_name_the_field(name, value, loc):
    with pytest.raises(Invalid) as caught:
        snvt.lookup(name).coerce(value)
    assert caught.value.issues[0].loc == loc


def test_user_defined_types_are_not_in_the_catalogue():
    assert snvt.lookup("UNVT_legState") is None
    assert snvt.is_user_defined("UNVT_legState")


def test_describe_gives_fields_units_and_ranges():
    described = snvt.lookup("SNVT_angle_deg").describe()
    assert described["number"] == 104
    assert described["fields"][0] == {
        "name": "angle",
        "kind": "number",
        "unit": "deg",
        "minimum": -359.98,
        "maximum": 360.0,
        "resolution": 0.02,
    }
