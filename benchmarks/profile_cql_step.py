"""Where a CQL gradient step's time goes: torch profiler, HalfCheetah shapes, per mode.

Run: ``python benchmarks/profile_cql_step.py [--steps 20] [--rounds 4] [--threads 2]``; writes the top
operators of each mode (fp32 eager with the default blocked critic, fp32 eager with SB3's critic
forward, bf16 eager with its default blocked critic and with SB3's forward under autocast) into
``results/profile_cql_step.md``. The modes are profiled in interleaved rounds of ``steps / rounds``
steps each, so that a slow phase of the (shared) machine falls on all of them alike; the operator
times are summed over the rounds, and each mode's ms per step is also given per round.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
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
    parser.add_argument("--rounds", type=int, default=4)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    dataset = make_dataset(pathlib.Path(tempfile.mkdtemp()), 5000)
    modes = (
        ("fp32 eager (default: blocked critic)", False, None),
        ("fp32 eager, SB3 critic forward", False, 0),
        ("bf16 eager (default: blocked critic)", True, None),
        ("bf16 eager, SB3 critic forward (autocast)", True, 0),
    )
    steps = {label: ours(dataset, 256, 2, bf16=bf16, compiled=False, block_rows=rows) for label, bf16, rows in modes}
    for step in steps.values():
        for _ in range(5):
            step()
    per_round = max(1, args.steps // args.rounds)
    self_us: dict[str, dict[str, float]] = {label: {} for label in steps}
    calls: dict[str, dict[str, int]] = {label: {} for label in steps}
    round_ms: dict[str, list[float]] = {label: [] for label in steps}
    for _ in range(args.rounds):
        for label, step in steps.items():
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                for _ in range(per_round):
                    step()
            events = prof.key_averages()
            round_ms[label].append(sum(e.self_cpu_time_total for e in events) / per_round / 1000)
            for event in events:
                self_us[label][event.key] = self_us[label].get(event.key, 0.0) + event.self_cpu_time_total
                calls[label][event.key] = calls[label].get(event.key, 0) + event.count
    n_steps = per_round * args.rounds
    sections = []
    for label in steps:
        total = sum(self_us[label].values())
        rounds = ", ".join(f"{ms:.1f}" for ms in round_ms[label])
        median = statistics.median(round_ms[label])
        mean = total / n_steps / 1000
        heading = f"## {label}: {mean:.1f} ms per step (profiled; median round {median:.1f}, rounds: {rounds})"
        lines = [heading, "",
                 "| operator | share of self time | ms per step | calls per step |", "|---|---|---|---|"]  # fmt: skip
        for key in sorted(self_us[label], key=self_us[label].get, reverse=True)[: args.rows]:
            lines.append(
                f"| {key} | {100 * self_us[label][key] / total:.1f}% | "
                f"{self_us[label][key] / n_steps / 1000:.2f} | {calls[label][key] / n_steps:.0f} |"
            )
        sections.append("\n".join(lines))
    text = (
        "HalfCheetah shapes, 2x256, batch 256, 10 sampled actions, 2 critics; the modes profiled in "
        f"{args.rounds} interleaved rounds of {per_round} steps each.\n\n" + "\n\n".join(sections)
    )
    path = write_results("profile_cql_step", text, {"round_ms": round_ms, "steps_per_round": per_round})
    print(path.read_text())


if __name__ == "__main__":
    main()
