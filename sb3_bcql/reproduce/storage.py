"""Writing the reproduction's files so that a reader (another job, on another machine) never sees half a file."""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any


def write_json(path: pathlib.Path, data: Any, indent: int | None = 1) -> None:
    """Write ``data`` as JSON to ``path``: whole, under a temporary name beside it first, then renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    partial.write_text(json.dumps(data, indent=indent))
    os.replace(partial, path)
