"""Shared helpers of the benchmarks: machine facts and the results files."""

from __future__ import annotations

import datetime
import json
import os
import pathlib
import platform
import sys

RESULTS = pathlib.Path(__file__).parent / "results"


def machine() -> dict:
    """What the numbers were measured on."""
    import torch

    cpu = platform.processor() or "unknown"
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
    return info


def write_results(name: str, markdown: str, data: dict) -> pathlib.Path:
    """Write ``results/<name>.md`` (the table, the machine, the command) and ``results/<name>.json``."""
    RESULTS.mkdir(exist_ok=True)
    command = "python " + " ".join([os.path.relpath(sys.argv[0]), *sys.argv[1:]])
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    info = machine()
    header = (
        f"# {name}\n\nMeasured {when} with `{command}`.\n\n"
        f"Machine: {info['cpu']}, {info['cores']} cores, torch {info['torch']} "
        f"({info['torch_threads']} threads), Python {info['python']}"
        + (f", GPU {info['cuda']}" if info["cuda"] else "")
        + ".\n\n"
    )
    path = RESULTS / f"{name}.md"
    path.write_text(header + markdown.strip() + "\n")
    (RESULTS / f"{name}.json").write_text(
        json.dumps({"command": command, "when": when, "machine": info, **data}, indent=2)
    )
    return path
