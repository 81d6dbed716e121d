"""The generator's behaviour against beta_G (paper Table 2 and Fig. 5) on a locally built dataset.

Trains a CQL reference policy on the dataset (``--reference-steps``), then for each beta_G fits a
``BoundaryStateGenerator`` for K steps with that reference and reports BCQL's
``boundary_diagnostics``: the KL divergence between generated and data states (Gaussian estimate),
the reference policy's entropy on generated vs data states, the mean distance moved and the
discriminator's accuracy.

Run: ``python benchmarks/bench_boundary.py --dataset cpu-sac20k/hopper/medium-v0 [--betas 0.2 0.5 1 2]``
(build the dataset first, e.g. with ``bench_learning.py``).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time


def main() -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from common import write_results

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--dataset", default="cpu-sac20k/hopper/medium-v0")
    parser.add_argument("--betas", type=float, nargs="+", default=[0.2, 0.5, 1.0, 2.0])
    parser.add_argument("--generator-steps", type=int, default=5000)
    parser.add_argument("--reference-steps", type=int, default=4000)
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    import torch as th

    th.set_num_threads(args.threads)
    os.environ.setdefault("MINARI_DATASETS_PATH", str(pathlib.Path(__file__).parent / "_work" / "minari"))
    from sb3_bcql import BCQL, CQL

    common = dict(policy_kwargs=dict(net_arch=args.hidden), batch_size=256, seed=args.seed)
    reference = CQL("MlpPolicy", None, dataset=args.dataset, **common).learn(args.reference_steps)
    rows = []
    data = {}
    for beta in args.betas:
        model = BCQL(
            "MlpPolicy", None, dataset=args.dataset, reference_policy=reference, generator_steps=args.generator_steps,
            generator_kwargs=dict(entropy_weight=beta, net_arch=[256, 256]), **common,
        )  # fmt: skip
        start = time.perf_counter()
        model.fit_boundary_generator()
        seconds = time.perf_counter() - start
        d = model.boundary_diagnostics(4096)
        data[beta] = {**d, "seconds": seconds}
        rows.append(
            f"| {beta} | {d['kl']:.3f} | {d['ref_entropy_generated']:.3f} | {d['ref_entropy_data']:.3f} | "
            f"{d['mean_distance']:.3f} | {d['discriminator_accuracy']:.2f} | {seconds:.0f} |"
        )
        print(rows[-1], flush=True)
    table = "\n".join(
        [
            f"Dataset `{args.dataset}`; reference: CQL, {args.reference_steps} steps, hidden {args.hidden}; generator "
            f"2x256, K = {args.generator_steps}, batch 256, lr 1e-4; diagnostics on 4096 data states (states are "
            "normalised, so distances are in units of the data's per-dimension std).",
            "",
            "| beta_G | KL(generated, data) | ref. entropy, generated | ref. entropy, data | mean distance | "
            "discriminator accuracy | fit seconds |",
            "|---|---|---|---|---|---|---|",
            *rows,
            "",
            "Paper Table 2 (walker2d-medium, D4RL): KL 0.08, 0.21, 0.34, 0.41, 0.57, 0.76 for beta_G 0.2, 0.4, 0.5, "
            "1.0, 1.5, 2.0 (their KL estimator is not stated; ours is a Gaussian fit).",
        ]
    )
    path = write_results("boundary_beta_sweep", table, {"results": data, "args": vars(args)})
    print(path.read_text())


if __name__ == "__main__":
    main()
