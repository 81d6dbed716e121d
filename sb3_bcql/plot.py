"""``python -m sb3_bcql.plot``: learning curves (normalised score vs gradient steps) from rl-zoo logs.

Example::

    python -m sb3_bcql.plot -f logs -a cql bcql -e Hopper-v5 -o hopper.png
"""

from __future__ import annotations

import argparse
import os

from sb3_bcql.common.cli import refuse
from sb3_bcql.zoo import ZOO_NAMES
from sb3_bcql.zoo.plots import PlotInputError, collect_curves, plot_curves


def _output_problem(output: str) -> str | None:
    """What is wrong with ``-o`` (a format matplotlib cannot write, a folder that does not exist), or ``None``."""
    from matplotlib.figure import Figure

    formats = Figure().canvas.get_supported_filetypes()
    extension = os.path.splitext(output)[1].lstrip(".").lower()
    if extension not in formats:
        return f"-o {output}: the image format must be one of {', '.join(sorted(formats))} (from the file's extension)"
    folder = os.path.dirname(output) or "."
    if not os.path.isdir(folder):
        return f"-o {output}: the folder {folder} does not exist"
    return None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_bcql.plot", description=__doc__.splitlines()[0])
    parser.add_argument("-f", "--folder", default="logs", help="rl-zoo log folder (the -f of train)")
    parser.add_argument("-a", "--algos", nargs="+", default=list(ZOO_NAMES))
    parser.add_argument("-e", "--env", required=True, help="env id, e.g. Hopper-v5")
    parser.add_argument("-k", "--key", default="normalized_results", help="array of evaluations.npz to plot")
    parser.add_argument("-o", "--output", default=None, help="image file (default: <env>_curves.png)")
    args = parser.parse_args(argv)
    output = args.output or f"{args.env.replace('/', '-')}_curves.png"
    problem = _output_problem(output)
    if problem:
        parser.error(problem)
    try:
        curves = collect_curves(args.folder, args.algos, args.env, key=args.key)
    except PlotInputError as error:
        refuse(f"{error}")
    if not curves:
        refuse(f"no evaluations.npz for {', '.join(args.algos)} on {args.env} under {args.folder}")
    ylabel = "normalised score" if args.key == "normalized_results" else args.key
    plot_curves(curves, output, title=args.env, ylabel=ylabel)
    print(f"{'algo':6s} {'dataset':40s} {'runs':>4s} {'final':>16s}")
    for curve in curves:
        mean, std = curve.final
        print(f"{curve.algo:6s} {curve.dataset:40s} {len(curve.runs):4d} {mean:8.1f} ± {std:5.1f}")
    print(f"wrote {output}")


if __name__ == "__main__":
    main()
