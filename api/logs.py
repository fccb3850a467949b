"""The server's log lines: JSON or plain text (``LOM_LOG_FORMAT``), each with its time and level.

Every line the server writes goes through one of two formatters: uvicorn's
own messages, the application's, and the access log that ``api.hygiene``
writes once a request (its fields ride on the record as ``access``).

* ``json``: one object a line, ``time`` (ISO 8601, UTC, milliseconds),
  ``level`` and ``logger`` first; an access line adds its fields
  (``request_id``, ``method``, ``path``, ``query``, ``status``, ``ms``,
  ``client``) at the top level, any other line its ``message``.
* ``text``: ``2026-12-17T11:00:00.123Z INFO lom.access GET /api/v1/health
  200 1.2 ms 127.0.0.1 id=…``, for a person reading a terminal.
"""

from __future__ import annotations

import logging
from datetime import UTC, datetime
from typing import Any, Final, Literal

import orjson

LogFormat = Literal["json", "text"]
ACCESS_LOGGER: Final = "lom.access"


def timestamp(record: logging.LogRecord) -> str:
    """The record's time, ISO 8601 in UTC with milliseconds."""
    at = datetime.fromtimestamp(record.created, UTC)
    return at.strftime("%Y-%m-%dT%H:%M:%S.") + f"{at.microsecond // 1000:03d}Z"


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        line: dict[str, Any] = {
            "time": timestamp(record),
            "level": record.levelname,
            "logger": record.name,
        }
        access = getattr(record, "access", None)
        if access is not None:
            line.update(access)
        else:
            line["message"] = record.getMessage()
        if record.exc_info:
            line["exception"] = self.formatException(record.exc_info)
        return orjson.dumps(line).decode()


class TextFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        access = getattr(record, "access", None)
        if access is not None:
            query = f"?{access['query']}" if access.get("query") else ""
            message = (
                f"{access['method']} {access['path']}{query} {access['status']} "
                f"{access['ms']} ms {access['client'] or '-'} id={access['request_id']}"
            )
        else:
            message = record.getMessage()
        line = f"{timestamp(record)} {record.levelname} {record.name} {message}"
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


FORMATTERS: Final[dict[LogFormat, type[logging.Formatter]]] = {
    "json": JsonFormatter,
    "text": TextFormatter,
}


def logging_config(log_format: LogFormat, *, access_log: bool) -> dict[str, Any]:
    """The ``logging.config.dictConfig`` of ``lom serve``: uvicorn's loggers and ours, one
    format; the access log on stdout (when on), everything else on stderr."""
    formatter = {"()": f"{__name__}.{FORMATTERS[log_format].__name__}"}
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "formatters": {"lom": formatter},
        "handlers": {
            "stderr": {
                "class": "logging.StreamHandler",
                "formatter": "lom",
                "stream": "ext://sys.stderr",
            },
            "stdout": {
                "class": "logging.StreamHandler",
                "formatter": "lom",
                "stream": "ext://sys.stdout",
            },
        },
        "loggers": {
            "uvicorn": {"handlers": ["stderr"], "level": "INFO", "propagate": False},
            "uvicorn.error": {"level": "INFO"},
            "uvicorn.access": {"handlers": [], "level": "WARNING", "propagate": False},
            ACCESS_LOGGER: {
                "handlers": ["stdout"] if access_log else [],
                "level": "INFO" if access_log else "WARNING",
                "propagate": False,
            },
        },
        "root": {"handlers": ["stderr"], "level": "WARNING"},
    }
