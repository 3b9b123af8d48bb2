"""The project's exception classes, in one place (no rclpy, no numpy).

Each is raised by one layer and caught by the command-line tools and the nodes, which
turn it into a clear message and an exit status:

========================  ======================================  =====================
class                     raised by                               exit status (CLI)
========================  ======================================  =====================
:class:`ParameterError`   ``core.parameters.validate``, nodes     2 (bad parameters)
:class:`BagError`         ``dataio.bagio`` (read, write, recover)  2 or 3
:class:`MissingTopic`     ``dataio.run_data.load_run``            2
:class:`IncompleteBag`    ``dataio.run_data.load_run``            3
:class:`Malformed`        ``dataio.cdr`` (bytes of a JointState)  (message dropped)
:class:`BadMessage`       ``ros.messages`` (layout, non-finite)   (message dropped)
:class:`ReplayError`      ``ros.replay_node``                     2
:class:`RunFailed`        ``compare`` (a run of the main job)     1
:class:`ComparisonInterrupted`  ``compare`` on SIGINT/SIGTERM     130
:class:`SweepError`       ``sweep`` (bad arguments)               2
========================  ======================================  =====================
"""

from __future__ import annotations

import os
from typing import Any, List, Union

PathLike = Union[str, "os.PathLike[str]"]


class ParameterError(ValueError):
    """A parameter set was refused; ``errors`` lists every reason."""

    def __init__(self, errors: List[str], source: str = ""):
        self.errors = list(errors)
        where = f" in {source}" if source else ""
        super().__init__(f"invalid parameters{where}:\n  " + "\n  ".join(self.errors))


class BagError(Exception):
    """A bag cannot be read or written as asked.

    Parameters
    ----------
    path : str or path-like
        The bag (directory or storage file).
    problem : str
        What is wrong, in words.

    Attributes
    ----------
    path : str
        The bag path.
    problem : str
        The problem without the path.
    """

    def __init__(self, path: PathLike, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"bag {self.path}: {problem}")


class MissingTopic(BagError):
    """The bag lacks a topic the analysis needs (the message names it)."""


class IncompleteBag(BagError):
    """The bag does not hold the whole run (``load_run`` with ``allow_incomplete=False``);
    ``completeness`` (a ``dataio.run_data.Completeness``) has the details."""

    def __init__(self, path: Any, problem: str, completeness: Any) -> None:
        super().__init__(path, problem)
        self.completeness = completeness


class Malformed(Exception):
    """Bytes that are not a valid little-endian CDR JointState."""


class BadMessage(ValueError):
    """A received message does not have the expected layout or holds non-finite values."""


class ReplayError(Exception):
    """A problem with the bag or the arguments of a replay (exit status 2)."""


class RunFailed(RuntimeError):
    """A run of the comparison failed (its launcher summary is the message)."""


class ComparisonInterrupted(Exception):
    """SIGINT/SIGTERM during a run of the comparison."""


class SweepError(ValueError):
    """Bad sweep arguments (the CLI exits with status 2)."""
