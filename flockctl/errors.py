"""The one user-error family of flockctl.

Anything a user can get wrong — a config key, a value, a run folder, a checkpoint, an episode
file, a scene that cannot be sampled — raises a subclass of ``UserError`` whose message is one
line naming the problem. ``flockctl.cli.main.main`` turns it into ``error: <message>`` on
stderr and exit code 2, in that one place; library callers catch ``UserError``.
"""

from __future__ import annotations


class UserError(Exception):
    """A problem with what was asked for (not a bug): one line, exit code 2 on the CLI."""

    def __init__(self, message: str) -> None:
        # One line, always: a multi-line message from a library is cut to its first line.
        first = next((ln.strip() for ln in str(message).splitlines() if ln.strip()), "")
        super().__init__(first or type(self).__name__)
