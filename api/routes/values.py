"""Values in batches: a gateway's reports of its devices' outputs, a tool's settings of inputs."""

from __future__ import annotations

from datetime import timedelta
from typing import Annotated, Any

from fastapi import Body
from pydantic import AwareDatetime, Field, TypeAdapter, ValidationError

from api.auth import READ, CallerDep
from api.deps import DatabaseDep, SettingsDep
from api.errors import status_for
from api.media import JSON_ONLY
from api.problems import Problem, problem_body
from api.routes import resource_router
from lom.access import Principal, Scope
from lom.errors import Forbidden, Invalid, LomError, Unauthenticated, from_validation
from lom.types import Identifier, Model, NodeId
from storage import values
from storage.types import utcnow

router = resource_router(prefix="/values", tags=["network variables"])


class ValueItem(Model):
    """One value: of variable ``nv`` of ``node``, at ``t`` (when it was measured; by default
    when the server accepts it)."""

    node: NodeId
    nv: Identifier
    value: Any = Field(description="As the variable's standard type has it (a SNVT's JSON)")
    t: AwareDatetime | None = None


class RefusedValue(Problem):
    """Why one item was not applied: a problem (RFC 9457) whose fields start at its index."""

    index: int


class ValuesAnswer(Model):
    applied: int = Field(description="How many items were applied")
    refused: list[RefusedValue] = Field(description="Each item not applied, by its index")
    etags: dict[str, str] = Field(description="Each written node's ETag now")


_DIRECTIONS: dict[Scope, values.Direction] = {Scope.write: "in", Scope.report: "out"}
"""Which variables each scope sets: inputs with ``write``, outputs with ``report``."""


def settable(caller: Principal) -> frozenset[values.Direction]:
    """The directions of variable ``caller`` may set; refused if none."""
    directions = frozenset(d for scope, d in _DIRECTIONS.items() if caller.has(scope))
    if directions:
        return directions
    wanted = "this needs the 'write' scope (to set inputs) or 'report' (to report outputs)"
    if caller.token_id is None:
        raise Unauthenticated(wanted)
    raise Forbidden(f"{wanted}; the token has {', '.join(sorted(caller.scopes)) or 'none'}")


@router.post("", dependencies=[READ, *JSON_ONLY])
def write_values(
    database: DatabaseDep,
    caller: CallerDep,
    settings: SettingsDep,
    items: Annotated[list[Any], Body(description="The values, each a ValueItem")],
) -> ValuesAnswer:
    """Apply a batch of values, each on its own: the valid ones are applied in one
    transaction, each refused one is answered with its index and field.  A batch of which
    no item could be applied is answered as a problem, each item's under ``refused``.

    An output is reported with the ``report`` scope (a device's gateway, its token limited
    to its nodes); an input is set with ``write``.  Each value is checked against its
    variable's standard type, delivered along the control model's connections, kept in its
    series, and made the current value if it is the latest.  It is not a model edit: the
    nodes' revisions move, and their history holds none of it."""
    if len(items) > settings.values_max_batch:
        raise Invalid(
            f"a batch holds at most {settings.values_max_batch} values (LOM_VALUES_MAX_BATCH)",
            loc=(settings.values_max_batch,),
        )
    directions = settable(caller)
    parsed, at, refused = _parsed(items)
    # the request's transaction, opened here once the batch is parsed, and committed in
    # this thread before the answer: SQLite's turn at the write gate (storage.db) holds
    # the batch's statements alone, neither its parsing nor a hop to another thread
    with database.write() as session:
        outcome = values.ingest(
            session,
            parsed,
            actor=caller,
            may_set=directions,
            source="rest",
            now=utcnow(),
            max_future=timedelta(seconds=settings.values_max_future_s),
        )
    # the service numbered the items it was given: back to their places in the batch
    refused += [(at[i], _renumbered(error, at[i])) for i, error in outcome.refused]
    refused.sort(key=lambda r: r[0])
    answers = [_refusal(index, error) for index, error in refused]
    if refused and not outcome.applied:
        raise _nothing_applied(refused, answers)
    return ValuesAnswer(applied=len(outcome.applied), refused=answers, etags=outcome.etags)


_ITEMS = TypeAdapter(list[ValueItem])
"""The whole batch validated at once (several times faster than an item at a time)."""


def _parsed(items: list[Any]) -> tuple[list[values.Value], list[int], list[tuple[int, LomError]]]:
    """The items that are well formed, the index of each in the batch, and why each other
    one is not."""
    try:
        valid = _ITEMS.validate_python(items)
    except ValidationError:  # one item or more is not: each is told on its own
        pass
    else:
        return (
            [values.Value(v.node, v.nv, v.value, v.t) for v in valid],
            list(range(len(valid))),
            [],
        )
    parsed: list[values.Value] = []
    at: list[int] = []
    refused: list[tuple[int, LomError]] = []
    for index, item in enumerate(items):
        try:
            one = ValueItem.model_validate(item)
        except ValidationError as exc:
            refused.append((index, from_validation(exc, (index,))))
            continue
        parsed.append(values.Value(one.node, one.nv, one.value, one.t))
        at.append(index)
    return parsed, at, refused


def _nothing_applied(refused: list[tuple[int, LomError]], answers: list[RefusedValue]) -> LomError:
    """A batch of which no item was applied, as one problem: of its items' kind when they
    share one (a single item outside reach is a 404, as anywhere else), each item's fields
    named, and each item's own problem under ``refused``."""
    kinds = {type(error) for _, error in refused}
    kind = kinds.pop() if len(kinds) == 1 else Invalid
    first = refused[0][1]
    return kind(
        f"no value of the batch was applied: item {refused[0][0]}: {first.message}",
        issues=[issue for _, error in refused for issue in error.issues],
        extra={"refused": [a.model_dump(mode="json", exclude_none=True) for a in answers]},
    )


def _renumbered(error: LomError, index: int) -> LomError:
    """``error`` of the service's item, its fields under ``index``, the item's in the batch."""
    return error.renamed(lambda loc: (index, *loc[1:]))


def _refusal(index: int, error: LomError) -> RefusedValue:
    body = problem_body(status_for(error), error.message, kind=type(error), issues=error.issues)
    return RefusedValue.model_validate({**body, "index": index})
