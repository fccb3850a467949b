"""Field-level rules of the domain models."""

import math

import pytest
from pydantic import ValidationError

from lom.adjacency import Edge
from lom.control import NetworkVariable
from lom.localisation import Quaternion
from lom.node import NodeCreate
from lom.performance import PerfRef, VirtualReference
from lom.versions import latest, sort_key


def _locs(exc: ValidationError) -> list[tuple]:
    return [tuple(e["loc"]) for e in exc.errors()]


@pytest.mark.parametrize("difficulty", [0, -1, math.inf, -math.inf, math.nan])
def test_difficulty_must_be_finite_and_positive(difficulty):
    with pytest.raises(ValidationError) as caught:
        Edge(to="b", difficulty=difficulty)
    assert _locs(caught.value) == [("difficulty",)]


def test_step_free_follows_the_kind_unless_given():
    assert Edge(to="b", difficulty=1, kind="lift").step_free is True
    assert Edge(to="b", difficulty=1, kind="stairs").step_free is False
    assert Edge(to="b", difficulty=1, kind="ramp", step_free=False).step_free is False
    with pytest.raises(ValidationError):
        Edge(to="b", difficulty=1, kind="stairs", step_free=True)


@pytest.mark.parametrize("node_id", ["Upper", "-lead", "trail-", "sp ace", "a/b", "", "x" * 129])
def test_node_ids_are_url_safe_slugs(node_id):
    with pytest.raises(ValidationError) as caught:
        NodeCreate(id=node_id, name="n")
    assert _locs(caught.value) == [("id",)]


def test_neuron_id_is_12_hex_digits_and_normalised():
    assert NodeCreate(id="a", name="n", neuron_id="04a1b2c3d4e5").neuron_id == "04A1B2C3D4E5"
    for bad in ("04A1B2C3D4E", "04A1B2C3D4E5F", "04A1B2C3D4EG"):
        with pytest.raises(ValidationError):
            NodeCreate(id="a", name="n", neuron_id=bad)


def test_quaternion_is_renormalised_within_tolerance_and_refused_beyond():
    q = Quaternion(w=0.7071, z=0.7071)
    assert math.isclose(q.w**2 + q.z**2, 1.0, abs_tol=1e-12)
    with pytest.raises(ValidationError):
        Quaternion(w=1.0, x=0.5)


def test_network_variable_type_number_is_filled_and_checked():
    nv = NetworkVariable(name="nvoAlphaPos", direction="out", type="SNVT_angle_deg")
    assert nv.type_number == 104
    assert nv.value == 0.0
    with pytest.raises(ValidationError) as caught:
        NetworkVariable(name="nvoX", direction="out", type="SNVT_angle_deg", type_number=8)
    assert _locs(caught.value) == [("type_number",)]
    with pytest.raises(ValidationError) as caught:
        NetworkVariable(name="nvoX", direction="out", type="SNVT_nonsense")
    assert _locs(caught.value) == [("type",)]
    with pytest.raises(ValidationError) as caught:
        NetworkVariable(name="nvoX", direction="out", type="SNVT_angle_deg", value=999)
    assert _locs(caught.value) == [("value",)]


def test_perf_reference_parses_and_rejects_malformed():
    ref = PerfRef.parse("perf://elma-leg/leg-afsm@1.2.3")
    assert (ref.device_type, ref.model, ref.version) == ("elma-leg", "leg-afsm", "1.2.3")
    assert str(ref) == "perf://elma-leg/leg-afsm@1.2.3"
    for bad in ("perf://elma-leg/leg-afsm", "http://x/y@1.0.0", "perf://A/b@1.0.0"):
        with pytest.raises(ValueError, match="reference"):
            PerfRef.parse(bad)
    with pytest.raises(ValidationError):
        VirtualReference(ref="perf://a/b@1.0.0", sha256="abc")


def test_versions_sort_semantically():
    assert latest(["1.9.0", "1.10.0", "1.10.0-rc.1"]) == "1.10.0"
    assert sort_key("2.0.0-alpha") < sort_key("2.0.0")
