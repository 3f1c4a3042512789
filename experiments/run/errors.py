"""The errors pipelines raise for requests they cannot carry out, so the command layer can
tell a usage problem (exit 2) from inputs that failed one by one (exit 1, recorded as rows)."""

from __future__ import annotations


class UsageError(ValueError):
    """The command cannot run as asked: a bad config key or value, a folder that does not hold
    what the command needs, a locked folder. The message is one line naming the culprit."""
