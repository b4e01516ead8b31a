"""Typed errors for user mistakes.

Every error a user can cause (a bad file, field or value) is a `FlexasmError`;
the CLI prints its message on one line and exits with code 2. Messages name the
file, field and value at fault.
"""

from __future__ import annotations


class FlexasmError(Exception):
    """Base class of errors caused by input; the message is shown to the user."""


class InputFileError(FlexasmError):
    """A file is missing, unreadable or malformed."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class MeshError(InputFileError):
    """A mesh is missing, not watertight, or in the wrong units."""


class RecordingError(InputFileError):
    """A recording or robot log is malformed (missing column, NaN, wrong joint count)."""


class ConfigError(FlexasmError):
    """A configuration value is impossible (names the field and the value)."""

    def __init__(self, field: str, value, problem: str):
        self.field = field
        self.value = value
        super().__init__(f"{field}={value!r}: {problem}")


class UnknownNameError(FlexasmError):
    """An unknown scenario, part or policy name."""

    def __init__(self, kind: str, name: str, known):
        known = sorted(known)
        super().__init__(f"unknown {kind} {name!r}; known: {', '.join(known)}")
