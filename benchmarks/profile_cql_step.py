"""Where a CQL gradient step's time goes: torch profiler, HalfCheetah shapes, per mode.

Run: ``python benchmarks/profile_cql_step.py [--layers 2] [--steps 20] [--rounds 4] [--threads 2]``; writes
the top operators of each mode (fp32 eager with the default blocked critic, fp32 eager with SB3's critic
forward, bf16 eager with its default blocked critic and with SB3's forward under autocast, and d3rlpy's
CQL in fp32) into ``results/profile_cql_step.md`` (``results/profile_cql_step_3x256.md`` with
``--layers 3``). The modes are profiled in interleaved rounds of ``steps / rounds`` steps each, so that a
slow phase of the (shared) machine falls on all of them alike; the operator times are summed over the
rounds, and each mode's ms per step is also given per round: as the sum of the operators' self times
(profiled; Python between operators, which d3rlpy has more of, is not in it), and as the wall time of
the same number of steps run just before without the profiler.

A summary table splits each mode's unprofiled step into its matmul operators (``mm``, ``addmm``,
``addmm_``, ``bmm``, ``baddbmm``; their profiled self times) and everything else, beside the step's
budget at 1.5x d3rlpy (d3rlpy's unprofiled ms per step / 1.5) and the time the step's matmul FLOPs
would take at the rate of one fp32 matmul of the step's dominant shape, timed in every round
(``bench_throughput.gemm_step``).
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import sys
import tempfile

import torch as th
from torch.profiler import ProfilerActivity, profile

D3RLPY = "d3rlpy CQL (fp32)"
#: the operators counted as matmuls in the summary
MATMUL_OPS = ("aten::mm", "aten::addmm", "aten::addmm_", "aten::bmm", "aten::baddbmm")
#: the fp32 matmul timed per round for the rate in the summary
GEMM_REPEATS = 20


def main() -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from bench_throughput import cql_step_flops, d3rlpy_step, gemm_step, make_dataset, ours, steps_per_second
    from common import write_results

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--layers", type=int, default=2, help="hidden layers of 256 units (actor and critics)")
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
    steps = {
        label: ours(dataset, 256, args.layers, bf16=bf16, compiled=False, block_rows=rows)
        for label, bf16, rows in modes
    }
    steps[D3RLPY] = d3rlpy_step(dataset, 256, args.layers)
    gemm, gemm_gflop = gemm_step(256)
    gemm_rates = []
    for step in steps.values():
        for _ in range(5):
            step()
    per_round = max(1, args.steps // args.rounds)
    self_us: dict[str, dict[str, float]] = {label: {} for label in steps}
    calls: dict[str, dict[str, int]] = {label: {} for label in steps}
    round_ms: dict[str, list[float]] = {label: [] for label in steps}
    wall_ms: dict[str, list[float]] = {label: [] for label in steps}  # the same steps, not profiled
    for _ in range(args.rounds):
        gemm_rates.append(steps_per_second(gemm, GEMM_REPEATS) * gemm_gflop)
        for label, step in steps.items():
            wall_ms[label].append(1000 / steps_per_second(step, per_round))
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                for _ in range(per_round):
                    step()
            events = prof.key_averages()
            round_ms[label].append(sum(e.self_cpu_time_total for e in events) / per_round / 1000)
            for event in events:
                self_us[label][event.key] = self_us[label].get(event.key, 0.0) + event.self_cpu_time_total
                calls[label][event.key] = calls[label].get(event.key, 0) + event.count
    n_steps = per_round * args.rounds
    shape = f"{args.layers}x256"
    step_gflop = cql_step_flops(256, args.layers) / 1e9
    gemm_rate = statistics.median(gemm_rates)
    at_gemm_rate = 1000 * step_gflop / gemm_rate
    budget = statistics.median(wall_ms[D3RLPY]) / 1.5
    summary = [
        f"Step: {step_gflop:.1f} GFLOP of matmuls in every mode. One fp32 matmul of the dominant shape (7936 x 256 "
        f"by 256 x 256) ran at {gemm_rate:.0f} GFLOP/s (median of the rounds, {min(gemm_rates):.0f}-"
        f"{max(gemm_rates):.0f}): the step's matmuls alone would take {at_gemm_rate:.1f} ms at that rate. "
        f"1.5x d3rlpy is a step of at most {budget:.1f} ms (d3rlpy's median unprofiled round / 1.5), leaving "
        f"{budget - at_gemm_rate:.1f} ms for everything but the matmuls at that rate.",
        "",
        "| mode | ms per step, not profiled (median round) | profiled | matmul operators, ms | their GFLOP/s "
        "| everything else (not profiled - matmuls), ms |",
        "|---|---|---|---|---|---|",
    ]
    for label in steps:
        matmul_ms = sum(us for key, us in self_us[label].items() if key in MATMUL_OPS) / n_steps / 1000
        wall, profiled = statistics.median(wall_ms[label]), statistics.median(round_ms[label])
        rate = f"{1000 * step_gflop / matmul_ms:.0f}" if "bf16" not in label else "(bf16)"
        summary.append(f"| {label} | {wall:.1f} | {profiled:.1f} | {matmul_ms:.1f} | {rate} | {wall - matmul_ms:.1f} |")
    sections = ["\n".join(summary)]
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
        f"HalfCheetah shapes, {shape}, batch 256, 10 sampled actions, 2 critics; the modes profiled in "
        f"{args.rounds} interleaved rounds of {per_round} steps each.\n\n" + "\n\n".join(sections)
    )
    name = "profile_cql_step" if args.layers == 2 else f"profile_cql_step_{shape}"
    data = {
        "round_ms": round_ms,
        "wall_ms": wall_ms,
        "steps_per_round": per_round,
        "gemm_gflops": gemm_rates,
        "step_gflop": step_gflop,
    }
    path = write_results(name, text, data)
    print(path.read_text())


if __name__ == "__main__":
    main()
