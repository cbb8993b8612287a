"""The one base of every error a user of rdsl can meet.

Each stage raises its own kind (`RdslError` for diagnostics, `PolicyError` for a policy file that
does not fit, `SessionError` for a call a session cannot take, …), and each of them derives from
`RdslUserError`, keeping its other bases (`SessionError` is still a `ValueError`). A caller of the
Python API can catch them all at once; `rdsl`'s `main` catches the base last, after its own handlers,
and prints `rdsl: error: MESSAGE` with exit status 1 rather than a traceback. docs/architecture.md
lists the hierarchy and tests/test_errors.py checks that every exception rdsl defines is in it (bar
the internal ones it lists).

This module is the lowest layer: it imports nothing from rdsl.
"""


class RdslUserError(Exception):
    """An error a user of rdsl can meet (in a game file, a flag, a policy, a log, a call of the API):
    its message says what is wrong, in words meant for that user, with no traceback needed."""
