"""Device-type registry service: versions, their life cycle and performance artefacts.

Functions take the caller's session and never commit: the request owns the
transaction.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
from collections.abc import Sequence
from datetime import datetime
from typing import Any, Literal

from sqlalchemy import Select, select
from sqlalchemy.orm import Session

from lom import merge_patch, rules, versions
from lom.device_types import (
    ArtefactCreate,
    ArtefactExport,
    ArtefactPublic,
    DeviceTypeCreate,
    DeviceTypeExport,
    DeviceTypePage,
    DeviceTypePublic,
    DeviceTypeSummary,
    DeviceTypeUpdate,
    DeviceTypeVersionExport,
    State,
    artefact_content_uri,
)
from lom.errors import (
    Conflict,
    Duplicate,
    InUse,
    Invalid,
    NotFound,
    ReadOnly,
    UnresolvedReference,
)
from lom.lom import LocalObjectModel
from lom.node import NodeCreate
from lom.pages import decode_cursor, encode_cursor
from lom.performance import PerfRef, VirtualReference
from storage import orm
from storage.types import utcnow

# -- device types -------------------------------------------------------------------------


def list_device_types(session: Session, *, limit: int, cursor: str | None) -> DeviceTypePage:
    """Device types in name order, a page at a time, each with its versions and states."""
    names = select(orm.DeviceType.name).distinct().order_by(orm.DeviceType.name)
    if cursor is not None:
        names = names.where(orm.DeviceType.name > decode_cursor(cursor))
    page = list(session.scalars(names.limit(limit + 1)))
    more = len(page) > limit
    rows = session.execute(
        select(orm.DeviceType.name, orm.DeviceType.version, orm.DeviceType.state).where(
            orm.DeviceType.name.in_(page[:limit])
        )
    ).all()
    grouped: dict[str, dict[str, State]] = {}
    for name, version, state in rows:
        grouped.setdefault(name, {})[version] = State(state)
    items = [
        DeviceTypeSummary(
            name=name,
            versions=sorted(states, key=versions.sort_key),
            latest=versions.latest(list(states)),
            states=states,
        )
        for name, states in sorted(grouped.items())
    ]
    return DeviceTypePage(items=items, next_cursor=encode_cursor(page[limit - 1]) if more else None)


def device_type_versions(session: Session, name: str) -> list[DeviceTypePublic]:
    rows = session.scalars(select(orm.DeviceType).where(orm.DeviceType.name == name)).all()
    if not rows:
        raise NotFound(f"no device type {name!r}", loc=("name",))
    return sorted((_public(r) for r in rows), key=lambda d: versions.sort_key(d.version))


def get_device_type(session: Session, name: str, version: str) -> DeviceTypePublic:
    return _public(_row(session, name, version))


def find_for_node(session: Session, name: str, version: str | None) -> orm.DeviceType:
    """The version a node is made from; the latest released one when none is named."""
    if version is not None:
        row = _lookup(session, name, version, lock="share")
        if row is None:
            raise UnresolvedReference(
                f"device type {name!r} has no version {version!r}", loc=("device_type_version",)
            )
        return row
    rows: list[orm.DeviceType] = list(
        session.scalars(_locked(select(orm.DeviceType).where(orm.DeviceType.name == name), "share"))
    )
    released = [r for r in rows if r.state == State.RELEASED]
    if not released:
        what = "has no released version" if rows else "is not registered"
        raise UnresolvedReference(f"device type {name!r} {what}", loc=("device_type",))
    return max(released, key=lambda r: versions.sort_key(r.version))


def create_device_type(session: Session, data: DeviceTypeCreate) -> DeviceTypePublic:
    if _lookup(session, data.name, data.version) is not None:
        raise Duplicate(
            f"device type {data.name!r} already has version {data.version!r}", loc=("version",)
        )
    _check_template(session, data)
    row = _new_type(data, state=State.DRAFT, created_at=utcnow())
    session.add(row)
    session.flush()
    return _public(row)


def update_device_type(
    session: Session, name: str, version: str, patch: dict[str, Any]
) -> DeviceTypePublic:
    row = _row(session, name, version, lock="update")
    if row.state != State.DRAFT:
        raise ReadOnly(f"{name}@{version} is {row.state}; only drafts change", loc=("version",))
    DeviceTypeUpdate.model_validate(patch)
    current = _public(row).model_dump(mode="json", include=set(DeviceTypeUpdate.model_fields))
    merged = DeviceTypeCreate.model_validate(
        {**merge_patch.apply(current, patch), "name": name, "version": version}
    )
    _check_template(session, merged)
    row.label = merged.label
    row.description = merged.description
    row.node_kind = merged.node_kind
    row.max_network_variables = merged.max_network_variables
    row.template = merged.template.model_dump(mode="json")
    session.flush()
    return _public(row)


def release_device_type(session: Session, name: str, version: str) -> DeviceTypePublic:
    row = _row(session, name, version, lock="update")
    _advance(row, State.DRAFT, State.RELEASED, f"{name}@{version}")
    return _public(row)


def deprecate_device_type(session: Session, name: str, version: str) -> DeviceTypePublic:
    row = _row(session, name, version, lock="update")
    _advance(row, State.RELEASED, State.DEPRECATED, f"{name}@{version}")
    return _public(row)


def _check_template(session: Session, data: DeviceTypeCreate) -> None:
    template = data.template
    probe = NodeCreate(
        id="template",
        name=data.name,
        lom=LocalObjectModel(
            performance=template.performance,
            control=template.control,
            localisation=template.localisation,
        ),
    )
    try:
        rules.check_node(probe, nv_limit=data.max_network_variables)
    except Invalid as exc:
        raise type(exc)(
            exc.message, issues=[type(i)(("template", *i.loc[1:]), i.message) for i in exc.issues]
        ) from exc
    if template.performance.reference is not None:
        check_reference(session, template.performance.reference, loc=("template", "performance"))


def _new_type(
    data: DeviceTypeCreate,
    *,
    state: State,
    created_at: datetime,
    released_at: datetime | None = None,
    deprecated_at: datetime | None = None,
) -> orm.DeviceType:
    return orm.DeviceType(
        name=data.name,
        version=data.version,
        state=state,
        label=data.label,
        description=data.description,
        node_kind=data.node_kind,
        max_network_variables=data.max_network_variables,
        template=data.template.model_dump(mode="json"),
        created_at=created_at,
        released_at=released_at,
        deprecated_at=deprecated_at,
    )


def _new_artefact(
    device_type: str,
    data: ArtefactCreate,
    *,
    state: State,
    created_at: datetime,
    released_at: datetime | None = None,
    deprecated_at: datetime | None = None,
) -> orm.PerformanceArtefact:
    content = decode_content(data.content_base64)
    return orm.PerformanceArtefact(
        device_type=device_type,
        model=data.model,
        version=data.version,
        state=state,
        media_type=data.media_type,
        description=data.description,
        sha256=hashlib.sha256(content).hexdigest(),
        size=len(content),
        content=content,
        created_at=created_at,
        released_at=released_at,
        deprecated_at=deprecated_at,
    )


Lock = Literal["update", "share"] | None
"""Row lock a lookup takes: writers lock what they check, so a concurrent
release or replacement cannot slip between the check and the commit
(PostgreSQL; SQLite has one writer at a time anyway)."""


def _locked(query: Select[Any], lock: Lock) -> Select[Any]:
    return query if lock is None else query.with_for_update(read=lock == "share")


def _lookup(
    session: Session, name: str, version: str, *, lock: Lock = None
) -> orm.DeviceType | None:
    query = select(orm.DeviceType).where(
        orm.DeviceType.name == name, orm.DeviceType.version == version
    )
    return session.scalars(_locked(query, lock)).one_or_none()


def _row(session: Session, name: str, version: str, *, lock: Lock = None) -> orm.DeviceType:
    row = _lookup(session, name, version, lock=lock)
    if row is None:
        raise NotFound(f"no device type {name}@{version}", loc=("version",))
    return row


def _public(row: orm.DeviceType) -> DeviceTypePublic:
    return DeviceTypePublic.model_validate(
        {
            "name": row.name,
            "version": row.version,
            "state": row.state,
            "label": row.label,
            "description": row.description,
            "node_kind": row.node_kind,
            "max_network_variables": row.max_network_variables,
            "template": row.template,
            "created_at": row.created_at,
            "released_at": row.released_at,
            "deprecated_at": row.deprecated_at,
        }
    )


def _advance(
    row: orm.DeviceType | orm.PerformanceArtefact, src: State, dst: State, what: str
) -> None:
    if row.state != src:
        raise Conflict(
            f"{what} is {row.state}; only a {src} version can become {dst}", loc=("state",)
        )
    row.state = dst
    if dst == State.RELEASED:
        row.released_at = utcnow()
    else:
        row.deprecated_at = utcnow()


# -- performance artefacts ----------------------------------------------------------------


def create_artefact(session: Session, device_type: str, data: ArtefactCreate) -> ArtefactPublic:
    if (
        session.scalar(select(orm.DeviceType.pk).where(orm.DeviceType.name == device_type).limit(1))
        is None
    ):
        raise NotFound(f"no device type {device_type!r}", loc=("name",))
    if _artefact(session, device_type, data.model, data.version) is not None:
        raise Duplicate(
            f"perf://{device_type}/{data.model}@{data.version} already exists", loc=("version",)
        )
    row = _new_artefact(device_type, data, state=State.DRAFT, created_at=utcnow())
    session.add(row)
    session.flush()
    return artefact_public(row)


def replace_artefact(
    session: Session, device_type: str, model: str, version: str, data: ArtefactCreate
) -> ArtefactPublic:
    row = _artefact_row(session, device_type, model, version, lock="update")
    if (data.model, data.version) != (model, version):
        raise Invalid("model and version must match the URL", loc=("version",))
    if row.state != State.DRAFT:
        raise ReadOnly(
            f"{_ref(row)} is {row.state}; released artefacts never change", loc=("version",)
        )
    users = referrers(session, _ref(row))
    if users:
        raise InUse(
            f"{_ref(row)} is referenced by {', '.join(users[:10])}; its sha256 is pinned there, "
            "so register a new version instead",
            loc=("version",),
        )
    content = decode_content(data.content_base64)
    row.content = content
    row.sha256 = hashlib.sha256(content).hexdigest()
    row.size = len(content)
    row.media_type = data.media_type
    row.description = data.description
    session.flush()
    return artefact_public(row)


def list_artefacts(session: Session, device_type: str) -> list[ArtefactPublic]:
    rows = session.scalars(
        select(orm.PerformanceArtefact).where(orm.PerformanceArtefact.device_type == device_type)
    ).all()
    return sorted(
        (artefact_public(r) for r in rows), key=lambda a: (a.model, versions.sort_key(a.version))
    )


def get_artefact(session: Session, device_type: str, model: str, version: str) -> ArtefactPublic:
    return artefact_public(_artefact_row(session, device_type, model, version))


def artefact_content(
    session: Session, device_type: str, model: str, version: str
) -> tuple[bytes, str, str]:
    """The artefact's bytes, media type and sha256."""
    row = _artefact_row(session, device_type, model, version)
    return row.content, row.media_type, row.sha256


def release_artefact(
    session: Session, device_type: str, model: str, version: str
) -> ArtefactPublic:
    row = _artefact_row(session, device_type, model, version, lock="update")
    _advance(row, State.DRAFT, State.RELEASED, _ref(row))
    return artefact_public(row)


def deprecate_artefact(
    session: Session, device_type: str, model: str, version: str
) -> ArtefactPublic:
    row = _artefact_row(session, device_type, model, version, lock="update")
    _advance(row, State.RELEASED, State.DEPRECATED, _ref(row))
    return artefact_public(row)


def referrers(session: Session, ref: str) -> list[str]:
    """Nodes and device-type versions whose performance model points at ``ref``."""
    found = [
        f"node {n}"
        for n in session.scalars(
            select(orm.Node.id).where(orm.Node.perf_ref == ref).order_by(orm.Node.id).limit(10)
        )
    ]
    for dt in session.scalars(select(orm.DeviceType).order_by(orm.DeviceType.name)):
        reference = (dt.template.get("performance") or {}).get("reference") or {}
        if reference.get("ref") == ref:
            found.append(f"device type {dt.name}@{dt.version}")
    return found


def resolve(session: Session, ref: str) -> ArtefactPublic:
    try:
        parsed = PerfRef.parse(ref)
    except ValueError as exc:
        raise Invalid(str(exc), loc=("ref",)) from exc
    row = _artefact(session, parsed.device_type, parsed.model, parsed.version)
    if row is None:
        raise NotFound(f"{ref} is not in the registry", loc=("ref",))
    return artefact_public(row)


def check_reference(session: Session, reference: VirtualReference, *, loc: tuple[str, ...]) -> None:
    """Raise unless ``reference`` names a registered artefact with that sha256."""
    parsed = reference.parsed
    row = _artefact(session, parsed.device_type, parsed.model, parsed.version, lock="share")
    if row is None:
        raise UnresolvedReference(
            f"{reference.ref} is not in the registry", loc=(*loc, "reference", "ref")
        )
    if row.sha256 != reference.sha256:
        raise UnresolvedReference(
            f"{reference.ref} has sha256 {row.sha256}, not {reference.sha256}",
            loc=(*loc, "reference", "sha256"),
        )


def decode_content(text: str) -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise Invalid(f"not valid base64: {exc}", loc=("content_base64",)) from exc


def artefact_public(row: orm.PerformanceArtefact) -> ArtefactPublic:
    return ArtefactPublic(
        device_type=row.device_type,
        model=row.model,
        version=row.version,
        ref=_ref(row),
        sha256=row.sha256,
        size=row.size,
        media_type=row.media_type,
        description=row.description,
        state=State(row.state),
        created_at=row.created_at,
        released_at=row.released_at,
        deprecated_at=row.deprecated_at,
        href=artefact_content_uri(row.device_type, row.model, row.version),
    )


def _ref(row: orm.PerformanceArtefact) -> str:
    return f"perf://{row.device_type}/{row.model}@{row.version}"


def _artefact(
    session: Session, device_type: str, model: str, version: str, *, lock: Lock = None
) -> orm.PerformanceArtefact | None:
    query = select(orm.PerformanceArtefact).where(
        orm.PerformanceArtefact.device_type == device_type,
        orm.PerformanceArtefact.model == model,
        orm.PerformanceArtefact.version == version,
    )
    return session.scalars(_locked(query, lock)).one_or_none()


def _artefact_row(
    session: Session, device_type: str, model: str, version: str, *, lock: Lock = None
) -> orm.PerformanceArtefact:
    row = _artefact(session, device_type, model, version, lock=lock)
    if row is None:
        raise NotFound(f"no perf://{device_type}/{model}@{version}", loc=("version",))
    return row


# -- export / import ----------------------------------------------------------------------


def export_all(session: Session) -> list[DeviceTypeExport]:
    types = session.scalars(select(orm.DeviceType)).all()
    artefacts = session.scalars(select(orm.PerformanceArtefact)).all()
    out: dict[str, DeviceTypeExport] = {}
    for row in sorted(types, key=lambda r: (r.name, versions.sort_key(r.version))):
        public = _public(row).model_dump(exclude={"name"})
        out.setdefault(row.name, DeviceTypeExport(name=row.name)).versions.append(
            DeviceTypeVersionExport.model_validate(public)
        )
    for a in sorted(
        artefacts, key=lambda r: (r.device_type, r.model, versions.sort_key(r.version))
    ):
        out.setdefault(
            a.device_type, DeviceTypeExport(name=a.device_type)
        ).performance_models.append(
            ArtefactExport(
                model=a.model,
                version=a.version,
                media_type=a.media_type,
                description=a.description,
                content_base64=base64.b64encode(a.content).decode(),
                state=State(a.state),
                sha256=a.sha256,
                created_at=a.created_at,
                released_at=a.released_at,
                deprecated_at=a.deprecated_at,
            )
        )
    return list(out.values())


def import_all(
    session: Session, bundle: Sequence[DeviceTypeExport], *, loc: tuple[str | int, ...]
) -> tuple[int, int]:
    """Add the bundle's device types and artefacts; identical ones already stored are kept.

    Returns (versions added, artefacts added).  A version or artefact that
    exists with different content is a conflict: released ones never change.
    """
    added_versions = added_artefacts = 0
    # every artefact first: a template may reference another type's artefact
    for i, dt in enumerate(bundle):
        for j, art in enumerate(dt.performance_models):
            here = (*loc, i, "performance_models", j)
            content = decode_content(art.content_base64)
            digest = hashlib.sha256(content).hexdigest()
            if art.sha256 is not None and art.sha256 != digest:
                raise Invalid("sha256 does not match content_base64", loc=(*here, "sha256"))
            existing = _artefact(session, dt.name, art.model, art.version)
            if existing is not None:
                if existing.sha256 != digest:
                    raise Duplicate(
                        f"{_ref(existing)} exists with other content", loc=(*here, "version")
                    )
                continue
            session.add(
                _new_artefact(
                    dt.name,
                    art,
                    state=art.state,
                    created_at=art.created_at or utcnow(),
                    released_at=art.released_at,
                    deprecated_at=art.deprecated_at,
                )
            )
            added_artefacts += 1
    session.flush()
    for i, dt in enumerate(bundle):
        for j, ver in enumerate(dt.versions):
            here = (*loc, i, "versions", j)
            template = ver.template.model_dump(mode="json")
            existing_type = _lookup(session, dt.name, ver.version)
            if existing_type is not None:
                if (
                    existing_type.template != template
                    or existing_type.max_network_variables != ver.max_network_variables
                ):
                    raise Duplicate(
                        f"{dt.name}@{ver.version} exists with another definition",
                        loc=(*here, "version"),
                    )
                continue
            create = DeviceTypeCreate.model_validate(
                {**ver.model_dump(include=set(DeviceTypeCreate.model_fields)), "name": dt.name}
            )
            try:
                _check_template(session, create)
            except Invalid as exc:
                raise exc.at(here) from exc
            session.add(
                _new_type(
                    create,
                    state=ver.state,
                    created_at=ver.created_at or utcnow(),
                    released_at=ver.released_at,
                    deprecated_at=ver.deprecated_at,
                )
            )
            added_versions += 1
        session.flush()
    return added_versions, added_artefacts
