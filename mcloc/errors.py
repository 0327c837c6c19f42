"""The one exception base of the project. Every error a user can cause (bad input, bad files, bad flags)
is a :class:`McLocError`: the CLIs catch it, and only it, print its one-line message and exit with its
``exit_code`` (2); anything else is a bug and keeps its traceback. Structured fields (such as the episode
at fault or the config key) travel as attributes, never inside the message to be parsed back."""

from __future__ import annotations

from typing import Any


class McLocError(Exception):
    exit_code = 2

    def __init__(self, message: str, **fields: Any):
        super().__init__(message)
        self.fields = fields
        for k, v in fields.items():
            setattr(self, k, v)
