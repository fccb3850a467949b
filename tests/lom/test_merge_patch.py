"""RFC 7396 merge patch, checked against the RFC's own examples (Appendix A)."""

import pytest

from lom import merge_patch

RFC_EXAMPLES = [
    ({"a": "b"}, {"a": "c"}, {"a": "c"}),
    ({"a": "b"}, {"b": "c"}, {"a": "b", "b": "c"}),
    ({"a": "b"}, {"a": None}, {}),
    ({"a": "b", "b": "c"}, {"a": None}, {"b": "c"}),
    ({"a": ["b"]}, {"a": "c"}, {"a": "c"}),
    ({"a": "c"}, {"a": ["b"]}, {"a": ["b"]}),
    ({"a": {"b": "c"}}, {"a": {"b": "d", "c": None}}, {"a": {"b": "d"}}),
    ({"a": [{"b": "c"}]}, {"a": [1]}, {"a": [1]}),
    (["a", "b"], ["c", "d"], ["c", "d"]),
    ({"a": "b"}, ["c"], ["c"]),
    ({"a": "foo"}, None, None),
    ({"a": "foo"}, "bar", "bar"),
    ({"e": None}, {"a": 1}, {"e": None, "a": 1}),
    ([1, 2], {"a": "b", "c": None}, {"a": "b"}),
    ({}, {"a": {"bb": {"ccc": None}}}, {"a": {"bb": {}}}),
]


@pytest.mark.parametrize(("target", "patch", "result"), RFC_EXAMPLES)
def test_apply_matches_rfc_7396_examples(target, patch, result):
    assert merge_patch.apply(target, patch) == result


def test_apply_does_not_change_its_arguments():
    target = {"a": {"b": 1}}
    patch = {"a": {"c": 2}}
    merge_patch.apply(target, patch)
    assert target == {"a": {"b": 1}}
    assert patch == {"a": {"c": 2}}


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ({"a": 1, "b": {"c": 2, "d": 3}}, {"a": 1, "b": {"c": 5}}),
        ({"a": [1, 2]}, {"a": [2]}),
        ({}, {"x": {"y": [1]}}),
        ({"gone": 1}, {}),
    ],
)
def test_diff_is_the_patch_that_turns_old_into_new(old, new):
    patch = merge_patch.diff(old, new)
    assert merge_patch.apply(old, patch) == new


def test_diff_of_equal_documents_is_empty():
    assert merge_patch.diff({"a": {"b": 1}}, {"a": {"b": 1}}) == {}


SAME = [
    ({"a": [1, {"b": "c"}]}, {"a": [1, {"b": "c"}]}, True),
    ({"a": 1, "b": 2}, {"b": 2, "a": 1}, True),  # key order is not content
    ({"a": 1}, {"a": 1.0}, False),
    ({"a": [True]}, {"a": [1]}, False),
    ({"a": 0.0}, {"a": -0.0}, True),  # equal numbers, written differently
    ({"a": {"b": None}}, {"a": {}}, False),
    ({"a": 2**70}, {"a": 2**70}, True),  # past what orjson writes
    ([1, 2], [2, 1], False),
]


@pytest.mark.parametrize(("a", "b", "expected"), SAME)
def test_same_is_json_equality(a, b, expected):
    assert merge_patch.same(a, b) is expected
    assert merge_patch.same(b, a) is expected
    assert (merge_patch.diff({"x": a}, {"x": b}) == {}) is expected
