"""The Khronos glTF validator (npm ``gltf-validator``, installed by ``make test``), from Python."""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "tools" / "validate_gltf.mjs"


def report(data: bytes, suffix: str = ".glb") -> dict[str, Any]:
    """The validator's issue summary for ``data`` (numErrors, numWarnings, messages ...)."""
    node = shutil.which("node")
    if node is None or not (ROOT / "node_modules" / "gltf-validator").is_dir():
        raise RuntimeError("the glTF validator is missing: run `make test`, which installs it")
    with tempfile.NamedTemporaryFile(suffix=suffix) as handle:
        handle.write(data)
        handle.flush()
        done = subprocess.run(
            [node, str(SCRIPT), handle.name], capture_output=True, text=True, check=True, cwd=ROOT
        )
    (found,) = json.loads(done.stdout)
    return dict(found)


def assert_valid(data: bytes, suffix: str = ".glb") -> None:
    found = report(data, suffix)
    errors = [m for m in found["messages"] if m["severity"] == 0]
    assert found["numErrors"] == 0, errors
