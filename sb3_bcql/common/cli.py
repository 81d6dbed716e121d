"""What the command lines share: one way to refuse."""

from __future__ import annotations

import sys
from typing import NoReturn


def refuse(message: str) -> NoReturn:
    """End a command that refuses its input: ``error: <message>`` on stderr, exit status 2 (argparse's, for any
    argument or setting refused before work began)."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)
