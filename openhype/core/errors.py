"""The error types of a refusal: bad user input, and a command that needs more memory than there is.

Raise `InputError("path/or/field: what is wrong")` anywhere below the CLI; the CLI prints the
message on one line and exits with `EXIT_BAD_INPUT` (2). `OutOfMemoryError` (an `InputError`, so every
place that ends a command in one line ends it the same way) exits with `EXIT_OUT_OF_MEMORY` (3) instead,
so a script tells "fix the input" from "use a bigger machine"; `exit_code` is the one map. Nothing else
is caught that way. A script outside the CLI (a benchmark) ends the same way by calling its `main`
through `run_script`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

EXIT_BAD_INPUT = 2
EXIT_OUT_OF_MEMORY = 3


class InputError(Exception):
    """Bad input from the user: a missing or corrupt file, a malformed field, wrong shapes."""


class OutOfMemoryError(InputError):
    """What a command needs does not fit in the memory the machine (or its cgroup) has left."""


def exit_code(error: InputError) -> int:
    """The exit code of a command that ends with `error`: `EXIT_OUT_OF_MEMORY` or `EXIT_BAD_INPUT`."""
    return EXIT_OUT_OF_MEMORY if isinstance(error, OutOfMemoryError) else EXIT_BAD_INPUT


def run_script(main: Callable[[], None]) -> None:
    """Run a script's `main`; an `InputError` prints `NAME: error: ...` on stderr (NAME: the script's
    file name) and exits with its `exit_code`, never a traceback."""
    name = Path(sys.argv[0]).stem if sys.argv and sys.argv[0] else "script"
    try:
        main()
    except InputError as error:
        print(f"{name}: error: {error}", file=sys.stderr)
        sys.exit(exit_code(error))
