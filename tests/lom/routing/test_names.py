"""Node ids to indices: prefix ranges and bulk lookups, sorted ids and recent ones alike."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from lom.routing import names as names_module
from lom.routing.names import NodeNames

IDS = st.lists(st.text("ab.c", min_size=1, max_size=5), unique=True, max_size=30)


def held(ids):
    return NodeNames.from_ids(ids) if ids else NodeNames(np.zeros(0, "S1"))


@given(sorted_in=IDS, added=IDS, prefixes=st.lists(st.text("ab.c", min_size=1, max_size=3)))
def test_ids_with_a_prefix_are_found_whether_sorted_in_or_added_since(sorted_in, added, prefixes):
    added = [i for i in added if i not in sorted_in]
    names = held(sorted_in)
    for i in added:
        names.add(i)
    ids = sorted_in + added
    found = names.with_prefix(prefixes)
    assert sorted(ids[i] for i in found) == sorted(i for i in ids if i.startswith(tuple(prefixes)))


@given(sorted_in=IDS, added=IDS, asked=IDS)
def test_find_returns_the_indices_of_the_held_ids_only(sorted_in, added, asked):
    added = [i for i in added if i not in sorted_in]
    names = held(sorted_in)
    for i in added:
        names.add(i)
    ids = sorted_in + added
    keys = np.array([a.encode() for a in asked], dtype=np.bytes_)
    found = names.find(keys if asked else np.zeros(0, "S1"))
    assert sorted(ids[i] for i in found) == sorted(a for a in asked if a in ids)


def test_find_stays_right_across_a_resort_and_longer_ids(monkeypatch):
    monkeypatch.setattr(names_module, "RESORT_AFTER", 3)
    names = NodeNames.from_ids(["b", "d"])
    assert names.find(np.array([b"d", b"z"])).tolist() == [1]  # keeps the sorted ids
    names.add("a-much-longer-id")  # widens the ids' array
    names.add("c")
    assert sorted(names.find(np.array([b"c", b"a-much-longer-id", b"b"])).tolist()) == [0, 2, 3]
    names.add("e")  # the third since the sort: sorted again
    assert sorted(names.find(np.array([b"e", b"c"])).tolist()) == [3, 4]
    assert names.with_prefix(["a-much", "e"]).tolist() == [2, 4]
