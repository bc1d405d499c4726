"""Typed exceptions raised by the core and the readers.

The CLI turns :class:`InputError` into one line on stderr (``error: <file>: <problem>``) and
exit code 2, :class:`SelfCheckFailed` into exit code 3 (the outputs are written); any other
:class:`GraycalError` is an internal failure (exit 1).
"""

from __future__ import annotations

from pathlib import Path


class GraycalError(Exception):
    """Base class of every error graycal raises on purpose."""


class InputError(GraycalError):
    """Something the user gave is unusable: a file, an option or the data in it.

    ``source`` names the file (or option) and ``problem`` says what is wrong with it, in one
    line, so that ``str(err)`` is directly the message a user reads.
    """

    def __init__(self, source: str | Path | None, problem: str):
        self.source = None if source is None else str(source)
        self.problem = problem
        super().__init__(problem if self.source is None else f"{self.source}: {problem}")

    def __reduce__(self):  # picklable across worker processes
        return (type(self), (self.source, self.problem))


class DatasetError(InputError):
    """A dataset file is missing, malformed or inconsistent."""


class ScenarioError(InputError):
    """A simulator scenario file has unknown keys or values of the wrong kind."""


class EstimationError(GraycalError):
    """The estimator cannot proceed (diverged, or the data cannot determine the result)."""


class FilterDiverged(EstimationError):
    """The calibration filter's state or innovations blew up (a start too far from the truth
    for its priors, or motion its motion prior does not cover)."""


class SelfCheckFailed(GraycalError):
    """The calibration finished and its outputs are written, but the self-check failed
    (``diagnostics.self_check``): the CLI exits with 3 and prints the reasons."""

    def __init__(self, reasons: list[str]):
        self.reasons = list(reasons)
        super().__init__("self-check failed: " + "; ".join(self.reasons))

    def __reduce__(self):
        return (type(self), (self.reasons,))


class InsufficientDataError(InputError):
    """The recording does not contain enough information (no target, too little motion)."""
