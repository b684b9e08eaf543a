"""The errors a user is shown: UsageError and ConfigError (imported by everyone, importing nothing).

The CLI turns either into one line on stderr and exit status 2; every other exception is a
bug and keeps its traceback.
"""

from __future__ import annotations


class UsageError(Exception):
    """A user error worth one clear line and exit status 2 (a bad argument, an unreadable
    file, a log without the data a job needs)."""


class ConfigError(UsageError, ValueError):
    """A config file or option that cannot be used (the message says which key and why)."""
