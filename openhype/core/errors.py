"""The one error type for bad user input.

Raise `InputError("path/or/field: what is wrong")` anywhere below the CLI; the CLI prints the
message on one line and exits with `EXIT_BAD_INPUT` (2). Nothing else is caught that way.
"""

EXIT_BAD_INPUT = 2


class InputError(Exception):
    """Bad input from the user: a missing or corrupt file, a malformed field, wrong shapes."""
