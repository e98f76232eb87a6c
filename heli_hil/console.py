"""What every console script shares: reporting a user mistake in one line."""

import sys


def fail(prog: str, error: Exception) -> int:
    """Print `prog: error: <message>` as one line on stderr; returns exit code 2."""
    message = " ".join(str(error).split())
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2
