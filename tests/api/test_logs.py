"""The server's log lines in both formats: time and level first, access fields kept whole."""

from __future__ import annotations

import json
import logging
import logging.config
import re

import pytest

from api.logs import FORMATTERS, logging_config

ACCESS = {
    "request_id": "r-1",
    "method": "GET",
    "path": "/api/v1/health",
    "query": "a=1",
    "status": 200,
    "ms": 1.25,
    "client": "127.0.0.1",
}
ISO_UTC = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z"


def record(message: str, *, level: int = logging.INFO, **extra: object) -> logging.LogRecord:
    made = logging.LogRecord("lom.access", level, __file__, 1, message, (), None)
    made.__dict__.update(extra)
    return made


def test_json_lines_lead_with_time_and_level_and_keep_the_access_fields():
    formatter = FORMATTERS["json"]()
    line = json.loads(formatter.format(record("GET /api/v1/health 200", access=ACCESS)))
    assert re.fullmatch(ISO_UTC, line.pop("time"))
    assert line == {"level": "INFO", "logger": "lom.access", **ACCESS}
    other = json.loads(formatter.format(record("the database is away", level=logging.WARNING)))
    assert (other["level"], other["message"]) == ("WARNING", "the database is away")


def test_text_lines_read_as_a_sentence_with_time_and_level():
    formatter = FORMATTERS["text"]()
    line = formatter.format(record("GET /api/v1/health 200", access=ACCESS))
    assert re.fullmatch(
        ISO_UTC + r" INFO lom\.access GET /api/v1/health\?a=1 200 1\.25 ms 127\.0\.0\.1 id=r-1",
        line,
    )
    assert formatter.format(record("plain", level=logging.ERROR)).endswith(
        " ERROR lom.access plain"
    )


@pytest.mark.parametrize("log_format", ["json", "text"])
def test_the_config_is_one_dictconfig_logging_accepts(log_format):
    config = logging_config(log_format, access_log=True)
    touched = [logging.getLogger(name) for name in config["loggers"]] + [logging.getLogger()]
    saved = [(one, one.handlers[:], one.level, one.propagate) for one in touched]
    logging.config.dictConfig(config)
    try:
        assert logging.getLogger("lom.access").isEnabledFor(logging.INFO)
        assert not logging.getLogger("uvicorn.access").handlers  # api.hygiene logs instead
    finally:  # as the other tests (caplog) expect to find them
        for one, handlers, level, propagate in saved:
            one.handlers[:] = handlers
            one.setLevel(level)
            one.propagate = propagate
