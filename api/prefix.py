"""Where the API lives: the one spelling of its URL prefix."""

from typing import Final

API_PREFIX: Final = "/api/v1"
