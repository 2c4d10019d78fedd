"""The one error type for bad input: it names the file and the fault."""

from __future__ import annotations

from pathlib import Path


class SceneFormatError(ValueError):
    """Bad scene input, refused at load.

    Attributes:
        path: the offending file or folder.
        problem: what is wrong with it, in words.
    """

    def __init__(self, path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
