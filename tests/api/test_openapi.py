"""The OpenAPI document passes the OpenAPI validator, and every reference in it resolves."""

from __future__ import annotations

import json
import re

import pytest
from openapi_spec_validator import validate

from api.main import create_app
from api.openapi import whole
from storage.config import Settings


@pytest.mark.parametrize("reads_need_token", [False, True])
def test_the_document_is_valid_openapi_with_no_local_defs(reads_need_token):
    document = create_app(
        Settings(database_url="sqlite://", reads_need_token=reads_need_token)
    ).openapi()
    validate(document)
    text = json.dumps(document)
    assert "$defs" not in text
    schemas = document["components"]["schemas"]
    refs = {r.split('"')[0] for r in text.split('"$ref": "')[1:]}
    assert {r.removeprefix("#/components/schemas/") for r in refs} <= set(schemas)


def test_nested_defs_are_hoisted_and_a_component_of_that_name_is_kept():
    document = {
        "paths": {
            "/x": {
                "patch": {
                    "requestBody": {
                        "content": {
                            "application/merge-patch+json": {
                                "schema": {
                                    "$defs": {
                                        "Inner": {
                                            "$defs": {"Deep": {"type": "integer"}},
                                            "properties": {"d": {"$ref": "#/$defs/Deep"}},
                                        },
                                        "Kept": {"type": "string"},
                                    },
                                    "properties": {
                                        "i": {"$ref": "#/$defs/Inner"},
                                        "k": {"$ref": "#/$defs/Kept"},
                                    },
                                }
                            }
                        }
                    }
                }
            }
        },
        "components": {"schemas": {"Kept": {"type": "string", "title": "FastAPI's"}}},
    }
    made = whole(document)
    schemas = made["components"]["schemas"]
    assert set(schemas) == {"Inner", "Deep", "Kept"}
    assert schemas["Kept"]["title"] == "FastAPI's"
    assert schemas["Inner"]["properties"]["d"] == {"$ref": "#/components/schemas/Deep"}
    assert "$defs" not in json.dumps(made)


def test_operation_ids_are_readable_and_unique():
    document = create_app(Settings(database_url="sqlite://")).openapi()
    ids = [op["operationId"] for ops in document["paths"].values() for op in ops.values()]
    assert len(ids) == len(set(ids))
    assert all(re.fullmatch(r"[a-z]+(?:[A-Z][a-z0-9]*)*", i) for i in ids), ids
    assert {"getNode", "listNodes", "findRoute", "createRun", "startRun"} <= set(ids)


def test_every_operation_refers_to_the_one_problem_schema():
    document = create_app(Settings(database_url="sqlite://")).openapi()
    problem = {"$ref": "#/components/schemas/Problem"}
    for path, ops in document["paths"].items():
        for method, op in ops.items():
            for status in ("4XX", "5XX"):
                content = op["responses"][status]["content"]
                assert content == {"application/problem+json": {"schema": problem}}, (method, path)
    assert document["components"]["schemas"]["Problem"]["required"] == ["title", "status", "detail"]


def test_a_one_value_literal_is_an_enum_not_a_const():
    document = create_app(Settings(database_url="sqlite://")).openapi()
    assert '"const"' not in json.dumps(document)
    speed = document["components"]["schemas"]["SimStart"]["properties"]["speed"]
    assert {"type": "string", "enum": ["max"]} in speed["anyOf"]
