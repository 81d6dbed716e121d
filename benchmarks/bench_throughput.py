"""Gradient steps per second of CQL against d3rlpy's CQL, on HalfCheetah shapes, in the same run.

Shapes: observations 17, actions 6, batch 256, 10 sampled actions per kind, two critics, hidden
layers 2x256 and 3x256. Our modes: fp32 eager (the default: blocked critic evaluation), fp32 eager
with SB3's critic forward (``critic_block_rows=0``, for comparison), fp32 + ``torch.compile``, bf16
eager (its default: the blocked critic in bf16), bf16 with SB3's critic forward under autocast,
bf16 + compile (the blocked critic, its default) and bf16 + compile with SB3's critic forward
compiled. Every measurement includes sampling the batch from the buffer. The modes are measured
in interleaved rounds (the median reported), so that noise on this shared machine hits them alike.
Also reports the fraction of the fp32 matmul ceiling each reaches: the FLOPs of a CQL step
(counted below) divided by the step time and by the fp32 GEMM rate, the median over the rounds of
that fraction. The GEMM (the step's dominant shape) is timed in every round beside the steps, so
that each round's fraction uses the GEMM rate of its own moment.

``--keep-freed-memory`` re-runs the whole benchmark (d3rlpy included) in a child process with glibc
told never to hand freed memory back to the OS (``MALLOC_MMAP_THRESHOLD_``,
``MALLOC_TRIM_THRESHOLD_``): under autograd PyTorch's CPU allocator frees the large activations
every step, and the kernel's page faults and zeroing on their next use can be a large part of a
bf16 step (d3rlpy, SB3's forward; our blocked critic writes into memory it keeps). Results go to
``throughput_keep_freed_memory.md``.

``--isolate`` runs each of our modes in a fresh process of its own, interleaved with a d3rlpy of its
own (its ratios are taken against that one). In one process the modes shape one another's heap:
glibc's mmap and trim thresholds follow the process's allocation history, and with them how many
page faults each step pays. Results go to ``throughput_isolated.md``.

``--device cuda`` measures on a GPU (results to ``throughput_cuda.md``; d3rlpy on the same GPU; CUDA
synchronised around every timed round; our models check finiteness every 1000 steps, their default
there, with the device-side guard in between, so that no step waits for the host). There the blocked
critic is off by default, so the modes are fp32 and bf16, each eager, compiled, and compiled with
``compile_mode="reduce-overhead"`` (CUDA graphs), plus bf16 eager with the blocked critic switched on
(``critic_block_rows=8192``: do the batched matmuls over the critics help there too?) (``CUDA_MODES``),
and d3rlpy runs a second time with its ``compile_graph=True`` (compiled, CUDA graphs; the ratios stay
against its default).
``benchmarks/gpu_check.sh`` runs it on a GPU machine without a network.

``--isolate --baseline DIR`` also runs each mode's process on the package of ``DIR`` (another checkout of
this repository, e.g. ``git worktree add DIR COMMIT``), interleaved mode by mode with this checkout's, each
beside its own d3rlpy: the speed of two versions of the code in one run (results to
``throughput_isolated_baseline.md``; the baseline's rows are marked ``(baseline)``). ``--tag NAME`` appends
``_NAME`` to any results file's name.

``--modes`` picks modes by name. A mode that raises (a CUDA-graph mode may, on a PyTorch that records
something it cannot replay) is dropped from the rounds and reported as failed in the results, and the
script exits with status 1 after writing them.

``--family`` measures IQL and TD3+BC against d3rlpy's IQL and TD3+BC instead (``benchmarks/family.py``; results
to ``throughput_family.md``).

Run: ``python benchmarks/bench_throughput.py [--steps 60] [--rounds 5] [--threads 2] [--keep-freed-memory]
[--isolate [--baseline DIR]] [--device cuda] [--modes NAME ...]``, or ``--family [--hidden 256 256]``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch as th

OBS, ACT, BATCH, N = 17, 6, 256, 10
#: glibc malloc settings of ``--keep-freed-memory``: no mmap for large blocks, no trimming of the heap
KEEP_FREED_MEMORY = {"MALLOC_MMAP_THRESHOLD_": str(2**32), "MALLOC_TRIM_THRESHOLD_": str(2**34)}


def cql_step_flops(hidden: int, layers: int, n_critics: int = 2) -> float:
    """Matmul FLOPs of one CQL step (forward = 2 * MACs; backward = 2 x forward).

    Critic rows with gradient: B data + 3NB sampled actions (critic loss) and B for the actor loss
    (which backpropagates through the critic to the actions); target critic: B rows forward only.
    Actor: 2B rows forward (s and s'), B of them backward.
    """
    q_macs = (OBS + ACT) * hidden + hidden * hidden * (layers - 1) + hidden
    pi_macs = OBS * hidden + hidden * hidden * (layers - 1) + hidden * 2 * ACT
    critic = n_critics * 2 * q_macs * ((1 + 3 * N) * BATCH * 3 + BATCH * 3 + BATCH)
    actor = 2 * pi_macs * (2 * BATCH + 2 * BATCH)
    return float(critic + actor)


def checkout_commit(tree: pathlib.Path) -> str:
    """The commit a checkout is at (``+ changes`` when its tracked files differ from it)."""

    def git(*command: str) -> str:
        return subprocess.run(["git", "-C", str(tree), *command], capture_output=True, text=True).stdout.strip()

    return git("rev-parse", "--short", "HEAD") + (" + changes" if git("status", "--porcelain", "-uno") else "")


def synchronize(device: str) -> None:
    if device.startswith("cuda"):
        th.cuda.synchronize()


def gemm_step(hidden: int, device: str = "cpu"):  # type: ignore[no-untyped-def]
    """One fp32 matmul of the step's dominant shape (all ``(1 + 3N) * B`` rows by a hidden layer),
    timed in the rounds like a step, and its GFLOP."""
    a = th.randn((1 + 3 * N) * BATCH, hidden, device=device)
    b = th.randn(hidden, hidden, device=device)

    def step() -> None:
        a @ b

    return step, 2 * a.shape[0] * hidden * hidden / 1e9


def make_dataset(root: pathlib.Path, steps: int = 20_000):
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    os.environ["MINARI_DATASETS_PATH"] = str(root)
    rng = np.random.default_rng(0)
    episodes = [
        EpisodeBuffer(
            id=i,
            observations=rng.normal(size=(1001, OBS)),
            actions=rng.uniform(-1, 1, size=(1000, ACT)).astype(np.float32),
            rewards=rng.normal(size=1000),
            terminations=np.zeros(1000, bool),
            truncations=np.r_[np.zeros(999, bool), True],
        )
        for i in range(steps // 1000)
    ]
    env = gym.make("HalfCheetah-v5")
    return minari.create_dataset_from_buffers(
        "bench/halfcheetah/throughput-v0", episodes, env=env, eval_env=env,  # eval_env: Minari warns if unset
        author="bench", author_email="bench@localhost", code_permalink="bench", algorithm_name="synthetic",
        description="synthetic", data_format="hdf5",
    )  # fmt: skip


def ours(  # type: ignore[no-untyped-def]
    dataset, hidden: int, layers: int, bf16: bool, compiled: bool, block_rows: int | None = None, device="cpu",
    compile_mode: str | None = None,
):  # fmt: skip
    from stable_baselines3.common.logger import Logger

    from sb3_bcql import CQL

    model = CQL(
        "MlpPolicy", None, dataset=dataset, batch_size=BATCH, cql_n_actions=N, seed=0, device=device,
        policy_kwargs=dict(net_arch=[hidden] * layers), use_bf16=bf16, compile=compiled,
        compile_mode=compile_mode, critic_block_rows=block_rows,
    )  # fmt: skip
    model.set_logger(Logger(folder=None, output_formats=[]))
    return lambda: model.train(1, BATCH)


def d3rlpy_step(dataset, hidden: int, layers: int, device: str = "cpu", compile_graph: bool = False):
    import d3rlpy
    from common import d3rlpy_dataset
    from d3rlpy.models.encoders import VectorEncoderFactory

    from sb3_bcql.common.data import load_transitions

    mdp = d3rlpy_dataset(load_transitions(dataset))
    algo = d3rlpy.algos.CQLConfig(
        batch_size=BATCH, n_action_samples=N, n_critics=2,
        actor_encoder_factory=VectorEncoderFactory([hidden] * layers),
        critic_encoder_factory=VectorEncoderFactory([hidden] * layers), compile_graph=compile_graph,
    ).create(device="cpu:0" if device == "cpu" else f"{device}:0")  # fmt: skip
    algo.build_with_dataset(mdp)

    def step() -> None:
        algo.update(mdp.sample_transition_batch(BATCH))

    return step


def steps_per_second(step, n_steps: int, device: str = "cpu") -> float:
    synchronize(device)
    start = time.perf_counter()
    for _ in range(n_steps):
        step()
    synchronize(device)
    return n_steps / (time.perf_counter() - start)


def interleaved_rates(
    steps: dict, rounds: int, n_steps: int, warmup: int, device: str = "cpu", errors: dict | None = None
) -> dict[str, list[float]]:
    """Steps/s of each callable, after ``warmup`` untimed steps, in ``rounds`` interleaved rounds.

    With ``errors``, a callable that raises is dropped (its rates too) and ``errors[name]`` says why;
    without, the exception propagates."""
    steps = dict(steps)

    def run(name: str, action) -> float | None:  # type: ignore[no-untyped-def]
        if errors is None:
            return action()
        try:
            return action()
        except Exception as error:  # noqa: BLE001 - reported in the results, and the exit status
            errors[name] = f"{type(error).__name__}: {error}".splitlines()[0][:300]
            print(f"{name} failed: {errors[name]}", file=sys.stderr)
            del steps[name]
            return None

    for name, step in list(steps.items()):
        run(name, lambda step=step: [step() for _ in range(warmup)])
    rates: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(rounds):
        for name, step in list(steps.items()):
            rate = run(name, lambda step=step: steps_per_second(step, n_steps, device))
            if rate is not None:
                rates[name].append(rate)
    return {name: values for name, values in rates.items() if name in steps}


#: our modes: the keyword arguments of :func:`ours` (``block_rows=None``: the default blocked critic)
MODES = {
    "fp32 eager (default)": dict(bf16=False, compiled=False),
    "fp32 eager, SB3 critic forward": dict(bf16=False, compiled=False, block_rows=0),
    "fp32 compile": dict(bf16=False, compiled=True),
    "bf16 eager": dict(bf16=True, compiled=False),
    "bf16 eager, SB3 critic forward (autocast)": dict(bf16=True, compiled=False, block_rows=0),
    "bf16 compile": dict(bf16=True, compiled=True),
    "bf16 compile, SB3 critic forward (compiled)": dict(bf16=True, compiled=True, block_rows=0),
    "fp32 compile, reduce-overhead (CUDA graphs)": dict(bf16=False, compiled=True, compile_mode="reduce-overhead"),
    "bf16 compile, reduce-overhead (CUDA graphs)": dict(bf16=True, compiled=True, compile_mode="reduce-overhead"),
    # the CPU default's blocked critic (the critics in batched matmuls), which GPUs do not take by default
    "bf16 eager, blocked critic (8192 rows)": dict(bf16=True, compiled=False, block_rows=8192),
}
#: modes left out on CPU: there ``reduce-overhead`` compiles as the default mode does, and 8192 rows is bf16's default
GPU_ONLY_MODES = (
    "fp32 compile, reduce-overhead (CUDA graphs)",
    "bf16 compile, reduce-overhead (CUDA graphs)",
    "bf16 eager, blocked critic (8192 rows)",
)
#: the modes measured by default on CPU
CPU_MODES = [name for name in MODES if name not in GPU_ONLY_MODES]
#: the modes measured by default on a GPU, where the critic takes SB3's forward by default (no blocked critic)
CUDA_MODES = [
    "fp32 eager (default)",
    "fp32 compile",
    "fp32 compile, reduce-overhead (CUDA graphs)",
    "bf16 eager",
    "bf16 compile",
    "bf16 compile, reduce-overhead (CUDA graphs)",
    "bf16 eager, blocked critic (8192 rows)",
]
PEER = "d3rlpy CQL"
#: d3rlpy with ``compile_graph=True`` (compiled, CUDA graphs), measured beside the others on a GPU
GRAPH_PEER = "d3rlpy CQL, compile_graph=True"
GEMM = "fp32 GEMM"


def measure(  # type: ignore[no-untyped-def]
    dataset, modes: list[str], layers: int, args: argparse.Namespace, errors: dict | None = None
) -> tuple[dict, list[float]]:
    """Steps/s per round of d3rlpy and of ``modes`` on ``dataset``, interleaved in this process, and
    the fp32 GEMM rate (GFLOP/s) of each round. A mode that fails goes into ``errors``."""
    gemm, gemm_gflop = gemm_step(256, args.device)
    steps = {PEER: d3rlpy_step(dataset, 256, layers, args.device)}
    if args.device != "cpu":  # d3rlpy's own fast GPU path: torch.compile and CUDA graphs
        steps[GRAPH_PEER] = d3rlpy_step(dataset, 256, layers, args.device, compile_graph=True)
    for name in modes:
        steps[name] = ours(dataset, 256, layers, device=args.device, **MODES[name])
    steps[GEMM] = gemm
    rates = interleaved_rates(steps, args.rounds, args.steps, args.warmup, args.device, errors)
    if PEER not in rates or GEMM not in rates:
        raise RuntimeError(f"the peer or the GEMM failed: {errors}")
    return rates, [rate * gemm_gflop for rate in rates.pop(GEMM)]


#: the suffix of a baseline mode's name in the results of ``--baseline``
BASELINE = " (baseline)"


def measure_isolated(layers: int, args: argparse.Namespace) -> dict[str, dict[str, list[float]]]:
    """Each mode in a fresh process of its own, with d3rlpy beside it: the modes' allocations do not
    shape one another's heap (glibc's dynamic mmap/trim thresholds follow a process's history). With
    ``args.baseline``, each mode's process on the baseline's package follows its process on this one."""
    trees = [("", None)] + ([(BASELINE, args.baseline)] if args.baseline else [])
    results = {}
    for name in args.modes:
        for suffix, tree in trees:
            env = dict(os.environ)
            if tree is not None:  # the baseline's package comes first on the path
                env["PYTHONPATH"] = os.pathsep.join([str(tree), *filter(None, [env.get("PYTHONPATH")])])
            with tempfile.TemporaryDirectory() as tmp:
                out = pathlib.Path(tmp) / "rates.json"
                command = [sys.executable, __file__, "--_child-mode", name, "--_child-out", str(out)]
                command += ["--hidden-layers", str(layers), "--rounds", str(args.rounds), "--steps", str(args.steps)]
                command += ["--warmup", str(args.warmup), "--threads", str(args.threads), "--device", args.device]
                subprocess.run(command, check=True, env=env)
                child = json.loads(out.read_text())
            child["rates"] = {(key + suffix if key == name else key): value for key, value in child["rates"].items()}
            results[name + suffix] = child
    return results


def table_rows(layers: int, rates: dict, peers: dict, gemms: dict) -> list[str]:
    """Markdown rows; ``peers[name]``: the d3rlpy rates measured in the rounds of mode ``name``,
    ``gemms[name]``: the fp32 GEMM rates (GFLOP/s) of the same rounds."""
    flops = cql_step_flops(256, layers)
    rows = []
    for name, values in rates.items():
        peer = np.asarray(peers[name])
        median = float(np.median(values))
        fraction = float(np.median(np.asarray(values) * flops / (np.asarray(gemms[name]) * 1e9)))
        # within a round the steps run back to back: the round's ratio cancels the machine's slower drift
        round_ratios = np.asarray(values) / peer
        rows.append(
            f"| {layers}x256 | {name} | {median:.1f} | {max(values):.1f} | {median / np.median(peer):.2f}x | "
            f"{np.median(round_ratios):.2f}x ({round_ratios.min():.2f}-{round_ratios.max():.2f}) | "
            f"{100 * fraction:.0f}% |"
        )
    every_round = gemms[PEER]  # the d3rlpy row's rounds are every round
    low, median, high = min(every_round), float(np.median(every_round)), max(every_round)
    rows.append(
        f"| {layers}x256 | (fp32 GEMM {median:.0f} GFLOP/s, rounds {low:.0f}-{high:.0f}; "
        f"step {flops / 1e9:.1f} GFLOP) | | | | | |"
    )
    return rows


def main() -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from common import write_results

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=60, help="timed steps per round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=15, help="untimed steps first (compilation)")
    parser.add_argument("--hidden-layers", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--keep-freed-memory", action="store_true", help="glibc keeps freed memory (see above)")
    parser.add_argument("--isolate", action="store_true", help="one process per mode, each with d3rlpy (see above)")
    parser.add_argument(
        "--baseline", type=pathlib.Path, help="with --isolate: also measure the package in this checkout"
    )
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--modes", nargs="+", choices=list(MODES), help="default: CPU_MODES, or CUDA_MODES on cuda")
    parser.add_argument("--tag", default=None, help="suffix of the results files (keeps an earlier run's)")
    parser.add_argument(
        "--family", action="store_true", help="IQL and TD3+BC against d3rlpy's (benchmarks/family.py), then stop"
    )
    parser.add_argument("--batch", type=int, default=256, help="batch size of --family")
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256], help="hidden layers of --family")
    parser.add_argument("--_child-mode", help=argparse.SUPPRESS)
    parser.add_argument("--_child-out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.family:
        import logging

        import family

        logging.getLogger("d3rlpy").setLevel(logging.ERROR)
        family.run_throughput(args)
        return
    device = args.device
    if device.startswith("cuda") and not th.cuda.is_available():
        raise SystemExit("--device cuda: PyTorch sees no CUDA device here.")
    results_name = "throughput" if device == "cpu" else f"throughput_{device.split(':')[0]}"
    args.modes = args.modes or (CPU_MODES if device == "cpu" else CUDA_MODES)  # resolved once, for every path
    if args.keep_freed_memory:
        if any(os.environ.get(key) != value for key, value in KEEP_FREED_MEMORY.items()):
            # malloc reads these at process start: run again as a child with them set
            env = {**os.environ, **KEEP_FREED_MEMORY}
            raise SystemExit(subprocess.call([sys.executable, *sys.argv], env=env))
        results_name += "_keep_freed_memory"
    if args.isolate:
        results_name += "_isolated"
    if args.baseline:
        if not args.isolate:
            parser.error("--baseline needs --isolate: two versions of the package run in processes of their own")
        if not (args.baseline / "sb3_bcql" / "__init__.py").is_file():
            parser.error(f"--baseline {args.baseline}: no sb3_bcql package there (a checkout of this repository)")
        results_name += "_baseline"
    if args.tag:
        results_name += f"_{args.tag}"
    th.set_num_threads(args.threads)
    import logging

    logging.getLogger("d3rlpy").setLevel(logging.ERROR)
    if args._child_mode:  # one mode of --isolate
        dataset = make_dataset(pathlib.Path(tempfile.mkdtemp()))
        import sb3_bcql

        rates, gemm = measure(dataset, [args._child_mode], args.hidden_layers[0], args)
        child = {"rates": rates, "gemm_gflops": gemm, "package": str(pathlib.Path(sb3_bcql.__file__).parent)}
        pathlib.Path(args._child_out).write_text(json.dumps(child))
        return
    dataset = None if args.isolate else make_dataset(pathlib.Path(tempfile.mkdtemp()))  # one for every shape
    rows, data, errors = [], {}, {}
    for layers in args.hidden_layers:
        shape_errors: dict[str, str] = {}
        if args.isolate:
            children = measure_isolated(layers, args)
            rates = {PEER: [r for child in children.values() for r in child["rates"][PEER]]}  # every child's d3rlpy
            rates.update({name: child["rates"][name] for name, child in children.items()})
            peers = {PEER: rates[PEER], **{name: child["rates"][PEER] for name, child in children.items()}}
            gemms = {name: child["gemm_gflops"] for name, child in children.items()}
            gemms[PEER] = [g for child in children.values() for g in child["gemm_gflops"]]  # as rates[PEER]
            packages = {name: child["package"] for name, child in children.items()}
        else:
            rates, gemm = measure(dataset, args.modes, layers, args, shape_errors)
            peers = dict.fromkeys(rates, rates[PEER])
            gemms = dict.fromkeys(rates, gemm)
        rows += table_rows(layers, rates, peers, gemms)
        rows += [f"| {layers}x256 | {name} | failed: {error} | | | | |" for name, error in shape_errors.items()]
        errors.update({f"{layers}x256 {name}": error for name, error in shape_errors.items()})
        data[f"{layers}x256"] = {
            "rates": rates,
            "peer_rates": peers,
            "gemm_gflops": gemms,
            "step_gflop": cql_step_flops(256, layers) / 1e9,
            **({"packages": packages} if args.isolate else {}),
        }
    table = "\n".join(
        [
            f"HalfCheetah shapes (obs {OBS}, act {ACT}), batch {BATCH}, {N} sampled actions per kind, 2 critics, "
            f"{args.threads} threads; {args.rounds} interleaved rounds of {args.steps} steps after {args.warmup} "
            "warm-up steps; batch sampling included. The rounds' ratios compare each mode with the d3rlpy steps "
            "of the same round, which cancels most of the machine's drift; so do the ceiling fractions, the "
            "median over the rounds of steps/s x step FLOP / the fp32 GEMM rate timed in the same round. "
            + (
                "Each mode ran in a process of its own beside its own d3rlpy and GEMM, against which its ratios "
                "and fractions are taken (the d3rlpy row pools all of them). "
                if args.isolate
                else "All modes ran in one process. "
            )
            + (
                f"Rows marked{BASELINE} ran the package of the checkout at {checkout_commit(args.baseline)}, each "
                "right after the same mode of this checkout (at "
                + checkout_commit(pathlib.Path(__file__).parent)
                + "). "
                if args.baseline
                else ""
            )
            + (f"Device {device} (ours with the default finite_check_freq: 1000 there). " if device != "cpu" else "")
            + (
                "glibc malloc keeps freed memory (" + ", ".join(f"{k}={v}" for k, v in KEEP_FREED_MEMORY.items()) + ")."
                if args.keep_freed_memory
                else "Default glibc malloc settings."
            ),
            "",
            "| hidden | implementation | steps/s (median) | (best) | vs d3rlpy (medians) "
            "| vs d3rlpy (median of the rounds' ratios, range) | of fp32 matmul ceiling |",
            "|---|---|---|---|---|---|---|",
            *rows,
            "",
            "Targets on CPU: default >= 1.25x d3rlpy; fastest mode >= 3x "
            "(fp32 + compile >= 1.5x, retired: see benchmarks/README.md)."
            + (" (No GPU targets are set.)" if device != "cpu" else ""),
        ]
    )
    data["errors"] = errors
    path = write_results(results_name, table, data)
    print(path.read_text())
    if errors:
        raise SystemExit(f"{len(errors)} mode(s) failed: see {path}")


if __name__ == "__main__":
    main()
