"""``--smoke``: every bench script, run at tiny sizes, so CI notices one that no longer runs.

A smoke run checks that the script, its servers and its peer still work end to
end and print their ratio; its figures mean nothing (``make bench-smoke``).
"""

from __future__ import annotations

import argparse
from typing import Any


def parse(parser: argparse.ArgumentParser, **small: Any) -> argparse.Namespace:
    """Parse the command line; with ``--smoke``, the options in ``small`` take those values."""
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="tiny sizes and seconds: checks the script still runs (CI), its figures mean nothing",
    )
    args = parser.parse_args()
    if args.smoke:
        for name, value in small.items():
            setattr(args, name, value)
    return args
