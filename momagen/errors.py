"""The exception hierarchy for user errors.

Anything derived from :class:`MomagenError` is a mistake in the user's input (a file, a field, a
name) and is shown by the command-line tools as one paragraph with a non-zero exit code and no
traceback. Every other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path


class MomagenError(Exception):
    """Base of every user-facing error."""


class SpecError(MomagenError):
    """A data file (robot spec, URDF, scene, task) is missing, malformed or inconsistent."""

    def __init__(self, file: str | Path, field: str | None, message: str) -> None:
        self.file = str(file)
        self.field = field
        self.message = message
        where = f"{self.file}, field '{field}'" if field else self.file
        super().__init__(f"{where}: {message}")


class UnknownNameError(MomagenError):
    """A name (robot, task, backend, object, frame) that is not registered."""

    def __init__(self, kind: str, name: str, valid: Iterable[str]) -> None:
        self.kind = kind
        self.name = name
        self.valid = sorted(valid)
        super().__init__(f"unknown {kind} '{name}'; valid {kind}s are: {', '.join(self.valid) or '(none)'}")


def read_yaml(path: str | Path, what: str) -> object:
    """Parse a YAML data file; a missing or malformed ``what`` file is a :class:`SpecError`."""
    import yaml  # imported here so that the error types stay importable without PyYAML

    path = Path(path)
    if path.is_dir():
        raise SpecError(path, None, f"is a folder, expected a {what} file (YAML)")
    if not path.is_file():
        raise SpecError(path, None, f"{what} file does not exist")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise SpecError(path, None, f"is not a text file, expected a {what} file (YAML)") from None
    except OSError as exc:
        raise SpecError(path, None, f"cannot be read ({exc.strerror or exc})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SpecError(path, None, f"is not valid YAML ({' '.join(str(exc).split())})") from None
