"""Loading a 1M-transition HalfCheetah-shaped Minari dataset into the buffer.

Compares, each in a fresh process (wall time and peak RSS above the process's baseline after imports):
- ``sb3_bcql``: ``load_transitions`` + ``OfflineReplayBuffer`` (what ``CQL(dataset=...)`` does);
- ``h5py``: reading the same per-episode arrays with h5py alone into float32 arrays (the floor);
- ``d3rlpy``: ``d3rlpy.datasets.get_minari`` on the same dataset (the peer).

Run: ``python benchmarks/bench_loading.py [--steps 1000000] [--repeats 3]``. The dataset is synthetic
(random arrays with HalfCheetah-v5's spaces, 1000-step episodes) and is built under
``benchmarks/_work/minari`` the first time.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys

DATASET_ID = "bench/halfcheetah/synthetic-v0"

CHILD = r"""
import json, os, resource, sys, time
method = sys.argv[1]
import numpy as np, h5py, torch, minari, gymnasium
from sb3_bcql.common.data import load_transitions, resolve_dataset
from sb3_bcql.common.buffers import OfflineReplayBuffer
if method == "d3rlpy":
    import d3rlpy
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
start = time.perf_counter()
if method == "sb3_bcql":
    ds = resolve_dataset(os.environ["DATASET_ID"])
    data = load_transitions(ds)
    buf = OfflineReplayBuffer(data, ds.observation_space, ds.action_space, device="cpu")
    n = buf.size()
elif method == "h5py":
    path = minari.storage.get_dataset_path(os.environ["DATASET_ID"]) / "data" / "main_data.hdf5"
    with h5py.File(path, "r") as f:
        keys = sorted(f.keys(), key=lambda k: int(k.split("_")[1]))
        steps = sum(int(f[k].attrs["total_steps"]) for k in keys)
        obs = np.empty((steps + len(keys), f[keys[0]]["observations"].shape[1]), np.float32)
        act = np.empty((steps, f[keys[0]]["actions"].shape[1]), np.float32)
        rew = np.empty(steps, np.float32); term = np.empty(steps, np.float32); trunc = np.empty(steps, np.float32)
        s = r = 0
        for k in keys:
            g = f[k]; t = len(g["rewards"])
            g["observations"].read_direct(obs, dest_sel=np.s_[r:r + t + 1]) if False else None
            obs[r:r + t + 1] = g["observations"][()]
            act[s:s + t] = g["actions"][()]; rew[s:s + t] = g["rewards"][()]
            term[s:s + t] = g["terminations"][()]; trunc[s:s + t] = g["truncations"][()]
            s += t; r += t + 1
    n = s
else:
    dataset, env = d3rlpy.datasets.get_minari(os.environ["DATASET_ID"])
    n = dataset.transition_count
elapsed = time.perf_counter() - start
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"method": method, "seconds": elapsed, "peak_mb": (peak - base) / 1024, "transitions": int(n)}))
"""


def build(steps: int) -> None:
    import gymnasium as gym
    import minari
    import numpy as np
    from minari.data_collector import EpisodeBuffer

    if DATASET_ID in minari.list_local_datasets():
        return
    env = gym.make("HalfCheetah-v5")
    rng = np.random.default_rng(0)
    length = 1000
    episodes = []
    for i in range(steps // length):
        episodes.append(
            EpisodeBuffer(
                id=i,
                observations=rng.normal(size=(length + 1, 17)),
                actions=rng.uniform(-1, 1, size=(length, 6)).astype(np.float32),
                rewards=rng.normal(size=length),
                terminations=np.zeros(length, bool),
                truncations=np.r_[np.zeros(length - 1, bool), True],
            )
        )
    minari.create_dataset_from_buffers(
        DATASET_ID, episodes, env=env, author="bench", author_email="bench@localhost", code_permalink="bench",
        algorithm_name="synthetic", description="synthetic HalfCheetah-shaped data", data_format="hdf5",
    )  # fmt: skip


def main() -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from common import WORK, write_results

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    os.environ["DATASET_ID"] = DATASET_ID
    build(args.steps)
    runs: dict[str, list[dict]] = {"sb3_bcql": [], "h5py": [], "d3rlpy": []}
    for _ in range(args.repeats):
        for method in runs:  # interleaved, so that machine noise hits all methods alike
            out = subprocess.run([sys.executable, "-c", CHILD, method], capture_output=True, text=True, check=True)
            runs[method].append(json.loads(out.stdout.strip().splitlines()[-1]))
    n = runs["sb3_bcql"][0]["transitions"]
    float32_mb = ((n + n // 1000) * 17 * 4 + n * 6 * 4 + 3 * n * 4) / 2**20
    best = {m: min(r["seconds"] for r in rs) for m, rs in runs.items()}
    peak = {m: min(r["peak_mb"] for r in rs) for m, rs in runs.items()}
    lines = [
        f"{n:,} transitions (HalfCheetah shapes, 1000-step episodes); float32 arrays (obs incl. final "
        f"observations, actions, rewards, terminations, truncations): {float32_mb:.0f} MB. "
        f"Best of {args.repeats} interleaved fresh-process runs.",
        "",
        "| method | wall time (s) | vs h5py | peak RSS increase (MB) | vs float32 arrays |",
        "|---|---|---|---|---|",
    ]
    for m in runs:
        lines.append(
            f"| {m} | {best[m]:.2f} | {best[m] / best['h5py']:.2f}x | {peak[m]:.0f} | {peak[m] / float32_mb:.2f}x |"
        )
    lines += ["", "Targets: sb3_bcql within 1.5x of h5py time, peak within 1.3x of the float32 arrays."]
    path = write_results("loading", "\n".join(lines), {"runs": runs, "float32_mb": float32_mb})
    print(path.read_text())


if __name__ == "__main__":
    main()
