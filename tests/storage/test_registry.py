"""The device-type registry at the storage level: versions and their states, what a node is
made from, artefacts and the references that pin them."""

from __future__ import annotations

import base64
import hashlib
from typing import Any

import pytest

from lom.device_types import ArtefactCreate, DeviceTypeCreate
from lom.errors import Conflict, Duplicate, ReadOnly, UnresolvedReference
from lom.performance import VirtualReference
from storage import registry


def version(session: Any, v: str, *, released: bool = True, limit: int = 62) -> None:
    registry.create_device_type(
        session, DeviceTypeCreate(name="servo", version=v, max_network_variables=limit)
    )
    if released:
        registry.release_device_type(session, "servo", v)


def test_a_node_is_made_from_the_latest_released_version_by_version_order(session):
    for v in ("1.2.0", "1.10.0", "1.9.3"):
        version(session, v)
    version(session, "2.0.0", released=False)  # a draft is nobody's default
    assert registry.find_for_node(session, "servo", None).version == "1.10.0"
    assert registry.find_for_node(session, "servo", "2.0.0").version == "2.0.0"
    registry.deprecate_device_type(session, "servo", "1.10.0")
    assert registry.find_for_node(session, "servo", None).version == "1.9.3"


@pytest.mark.parametrize(
    ("name", "v", "says"),
    [
        ("valve", None, "device type 'valve' is not registered"),
        ("servo", None, "device type 'servo' has no released version"),
        ("servo", "9.9.9", "device type 'servo' has no version '9.9.9'"),
    ],
)
def test_what_no_node_can_be_made_from(session, name, v, says):
    version(session, "1.0.0", released=False)
    with pytest.raises(UnresolvedReference) as refused:
        registry.find_for_node(session, name, v)
    assert refused.value.message == says


def test_a_version_moves_draft_released_deprecated_and_only_a_draft_changes(session):
    version(session, "1.0.0", released=False)
    assert registry.update_device_type(session, "servo", "1.0.0", {"label": "Servo"}).label == (
        "Servo"
    )
    with pytest.raises(Conflict, match="only a released version can become deprecated"):
        registry.deprecate_device_type(session, "servo", "1.0.0")
    released = registry.release_device_type(session, "servo", "1.0.0")
    assert released.released_at is not None
    with pytest.raises(ReadOnly, match="only drafts change"):
        registry.update_device_type(session, "servo", "1.0.0", {"label": "Other"})
    with pytest.raises(Conflict, match="only a draft version can become released"):
        registry.release_device_type(session, "servo", "1.0.0")
    with pytest.raises(Duplicate, match="already has version"):
        version(session, "1.0.0")


def test_a_reference_pins_an_artefact_by_its_sha256(session):
    version(session, "1.0.0")
    content = b'[{"kind": "servo", "slew_deg_s": 60}]'
    made = registry.create_artefact(
        session,
        "servo",
        ArtefactCreate(
            model="afsm", version="1.0.0", content_base64=base64.b64encode(content).decode()
        ),
    )
    digest = hashlib.sha256(content).hexdigest()
    assert (made.ref, made.sha256, made.size) == ("perf://servo/afsm@1.0.0", digest, len(content))
    assert made.href == "device-types/servo/performance-models/afsm/versions/1.0.0/content"
    assert registry.resolve(session, made.ref) == made
    registry.check_reference(
        session, VirtualReference(ref=made.ref, sha256=digest), loc=("performance",)
    )
    for ref, sha, field in (
        ("perf://servo/afsm@1.0.1", digest, "ref"),
        (made.ref, "0" * 64, "sha256"),
    ):
        with pytest.raises(UnresolvedReference) as refused:
            registry.check_reference(
                session, VirtualReference(ref=ref, sha256=sha), loc=("performance",)
            )
        assert refused.value.issues[0].loc == ("performance", "reference", field)
