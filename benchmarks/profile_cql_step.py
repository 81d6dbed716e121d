"""Where a CQL gradient step's time goes: torch profiler, HalfCheetah shapes, per mode.

Run: ``python benchmarks/profile_cql_step.py [--steps 20] [--threads 2]``; writes the top operators
of each mode (fp32 eager with the default blocked critic, fp32 eager with SB3's critic forward,
bf16 eager with its default blocked critic and with SB3's forward under autocast) into
``results/profile_cql_step.md``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

import torch as th
from torch.profiler import ProfilerActivity, profile


def main() -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from bench_throughput import make_dataset, ours
    from common import write_results

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rows", type=int, default=12)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    dataset = make_dataset(pathlib.Path(tempfile.mkdtemp()), 5000)
    sections = []
    modes = (
        ("fp32 eager (default: blocked critic)", False, None),
        ("fp32 eager, SB3 critic forward", False, 0),
        ("bf16 eager (default: blocked critic)", True, None),
        ("bf16 eager, SB3 critic forward (autocast)", True, 0),
    )
    for label, bf16, block_rows in modes:
        step = ours(dataset, 256, 2, bf16=bf16, compiled=False, block_rows=block_rows)
        for _ in range(5):
            step()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(args.steps):
                step()
        events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
        total = sum(e.self_cpu_time_total for e in events)
        lines = [f"## {label}: {total / args.steps / 1000:.1f} ms per step (profiled)", "",
                 "| operator | share of self time | ms per step | calls per step |", "|---|---|---|---|"]  # fmt: skip
        for event in events[: args.rows]:
            lines.append(
                f"| {event.key} | {100 * event.self_cpu_time_total / total:.1f}% | "
                f"{event.self_cpu_time_total / args.steps / 1000:.2f} | {event.count / args.steps:.0f} |"
            )
        sections.append("\n".join(lines))
    text = "HalfCheetah shapes, 2x256, batch 256, 10 sampled actions, 2 critics.\n\n" + "\n\n".join(sections)
    path = write_results("profile_cql_step", text, {})
    print(path.read_text())


if __name__ == "__main__":
    main()
