"""The core's user-facing errors: one small hierarchy that the command line and the add-on translate.

Every :class:`CoreError` carries a one-line message a user can act on: it names the file, argument or
value at fault and, where there is one, the fix. The command line prints ``error: <message>`` and exits
with 1; the add-on shows it with ``self.report`` or in its status line. Anything else that escapes is a
bug, not a user error.
"""

from __future__ import annotations


class CoreError(Exception):
    """A problem the user can fix (bad input, a missing or damaged file); the message is one clear line."""


class UsageError(CoreError, ValueError):
    """A command-line argument or option value is wrong (out of range, malformed, contradictory)."""
