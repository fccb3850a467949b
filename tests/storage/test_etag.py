from datetime import UTC, datetime, timedelta

from storage.nodes import etag


def test_etag_changes_with_revision_and_with_creation_time():
    t = datetime(2026, 1, 1, tzinfo=UTC)
    assert etag(1, t) != etag(2, t)
    assert etag(1, t) != etag(1, t + timedelta(milliseconds=1))
    assert etag(3, t) == etag(3, t)
