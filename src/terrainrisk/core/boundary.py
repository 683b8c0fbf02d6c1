"""The error boundary of every entry point (the stages, ``terrainrisk predict``,
``tools/compose_params.py``).

An expected failure (a TerrainRiskError: bad params, input or output; an OSError: a file that
cannot be read or written) becomes one line on stderr and exit status 2. An unexpected exception
keeps its traceback, followed by a line saying it is a bug, and exit status 1.
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable

from terrainrisk.core.errors import TerrainRiskError


def one_line(exc: BaseException) -> str:
    """The one-line message of an expected failure."""
    if isinstance(exc, OSError) and not isinstance(exc, TerrainRiskError):
        name = exc.filename if exc.filename is not None else ""
        reason = exc.strerror or str(exc)
        text = f"{name}: {reason}" if name else reason
    else:
        text = str(exc)
    return " ".join(text.split())


def error_boundary(fn: Callable[[], object], program: str) -> int:
    """Run ``fn``: 0, or 2 with one line for an expected failure, or a traceback and 1."""
    try:
        fn()
    except TerrainRiskError as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except SystemExit:
        raise
    except BaseException:
        traceback.print_exc()
        print(
            f"error: this is a bug in {program} (an unexpected exception above); please report it "
            "with the command line and the traceback",
            file=sys.stderr,
        )
        return 1
    return 0
