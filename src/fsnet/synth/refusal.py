"""Why the generator refuses an output folder, and what resolves it, worded for the command the user ran.

The generator knows what resolves a refusal (regenerate, resume, another folder, ...) but not which command
runs it: ``fsnet-synth`` has the options ``overwrite=true``, ``resume=true`` and ``root=``, while
``fsnet-train`` generates its default dataset into ``data.root`` and has none of them. So a
:class:`DatasetExistsError` carries the problem and its :class:`Fix` es, and each command words the fixes in
its own terms (:data:`WORDINGS`, :meth:`DatasetExistsError.worded`); ``str()`` gives fsnet-synth's wording,
whose option names are also the fields of :class:`fsnet.synth.config.SynthConfig`.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum
from pathlib import Path


class Fix(Enum):
    """What resolves a refusal, independent of how a command spells it."""

    OVERWRITE = "overwrite"
    """Regenerate from scratch (fsnet-synth removes only what it wrote before)."""
    RESUME = "resume"
    """Complete an interrupted run with the config it was started with."""
    SAME_CONFIG = "same_config"
    """Resume with the config of the interrupted run."""
    OTHER_ROOT = "other_root"
    """Generate into another folder."""
    REMOVE = "remove"
    """Remove the data that is in the way by hand (the generator never deletes what it did not write)."""


RESUME_COMMAND = "fsnet-synth root={root} resume=true"
"""The command that completes an interrupted generation into ``{root}`` (with the settings it was started
with)."""

WORDINGS: dict[str, dict[Fix, str]] = {
    "fsnet-synth": {
        Fix.OVERWRITE: "pass overwrite=true to regenerate it",
        Fix.RESUME: "resume=true to complete an interrupted run with the same config",
        Fix.SAME_CONFIG: "use the same config to resume",
        Fix.OTHER_ROOT: "choose another root=",
        Fix.REMOVE: "remove it yourself",
    },
    "fsnet-train": {
        Fix.OVERWRITE: "delete the folder",
        Fix.RESUME: f"complete the interrupted generation with `{RESUME_COMMAND}` and the settings it was "
                    "started with",
        Fix.SAME_CONFIG: "use the data.generate settings the folder was generated with",
        Fix.OTHER_ROOT: "point data.root elsewhere",
        Fix.REMOVE: "remove it yourself",
    },
}
"""Per command, how it words each fix; ``{root}`` stands for the output folder."""


def _join(items: Sequence[str]) -> str:
    if len(items) <= 2:
        return " or ".join(items)
    return ", ".join(items[:-1]) + ", or " + items[-1]


class DatasetExistsError(FileExistsError):
    """The output folder already holds data and the config does not allow touching it.

    Args:
        root: the output folder.
        problem: what is in the way, without the remedy (one sentence, no final full stop).
        fixes: what resolves it, in the order to suggest.
    """

    def __init__(self, root: str | Path, problem: str, fixes: Sequence[Fix]):
        self.root = Path(root)
        self.problem = problem
        self.fixes = tuple(fixes)
        super().__init__(self.worded("fsnet-synth"))

    def worded(self, command: str) -> str:
        """The message with the fixes in the terms of ``command`` (a key of :data:`WORDINGS`).

        Raises:
            ValueError: unknown command.
        """
        if command not in WORDINGS:
            raise ValueError(f"command must be one of {tuple(WORDINGS)}, got {command!r}")
        fixes = _join([WORDINGS[command][fix].format(root=self.root) for fix in self.fixes])
        return f"{self.problem}. {fixes[:1].upper()}{fixes[1:]}" if fixes else self.problem

    def __reduce__(self):  # pickles (e.g. from a worker process) although __init__ takes other arguments
        return type(self), (self.root, self.problem, self.fixes)
