"""The generator's behaviour against beta_G (paper Table 2 and Fig. 5) on small tasks.

The ``beta`` experiment of ``python -m sb3_bcql.reproduce`` (``sb3_bcql/reproduce/experiments.py``) at the
budget of the options: a CQL reference policy per seed (``--steps`` gradient steps), then for each beta_G a
``BoundaryStateGenerator`` (2x256) fitted for K steps with that reference, and BCQL's ``boundary_diagnostics``:
the KL divergence between generated and data states (Gaussian estimate), the reference policy's entropy on
generated vs data states, the mean distance moved (states are normalised: in units of the data's std).

Run: ``python benchmarks/bench_boundary.py [--tasks Hopper-v5:medium] [--betas 0.2 0.5 1 2]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import add_scale_arguments, bench_scale, results_name, run_experiment  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_scale_arguments(parser, tasks=("Hopper-v5:medium",), steps=4000)
    parser.set_defaults(generator_steps=5000, data_steps=50_000, sac_steps=20_000)
    parser.add_argument("--betas", type=float, nargs="+", default=[0.2, 0.5, 1.0, 2.0])
    parser.add_argument("--states", type=int, default=4096, help="data states of the diagnostics")
    args = parser.parse_args()
    scale = bench_scale(args, "beta", betas=tuple(args.betas), diagnostic_states=args.states)
    intro = [
        f"The boundary generator against beta_G: 2x256 networks, K = {scale.generator_steps}, batch 256, lr 1e-4, "
        f"its reference policy each seed's CQL; diagnostics on {scale.diagnostic_states} data states. Paper Table 2 "
        "(walker2d-medium, D4RL): KL 0.08, 0.21, 0.34, 0.41, 0.57, 0.76 for beta_G 0.2, 0.4, 0.5, 1.0, 1.5, 2.0 "
        "(their KL estimator is not stated; ours is a Gaussian fit)."
    ]
    run_experiment(results_name("boundary_beta_sweep", args), scale, intro)


if __name__ == "__main__":
    main()
