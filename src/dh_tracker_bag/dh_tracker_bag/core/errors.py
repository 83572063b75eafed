"""The package's one exception type: a bag problem, naming the file and what is wrong."""

from __future__ import annotations

from pathlib import Path

__all__ = ["BagError"]


class BagError(Exception):
    """A bag cannot be written, read or recovered.

    Attributes:
        path: the bag directory or file concerned.
        problem: what is wrong with it (and, where there is one, what to do).
    """

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
