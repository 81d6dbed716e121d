"""What every line plot of the package does after drawing: labels, legend, and the optional image file."""

from __future__ import annotations

import os
from typing import Any


def finish_axes(ax: Any, xlabel: str, ylabel: str, title: str, output: str | os.PathLike | None) -> Any:
    """Label ``ax``, add its legend and, if ``output`` is given, write its figure there; returns ``ax``."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    if output is not None:
        ax.figure.tight_layout()
        ax.figure.savefig(output)
    return ax
