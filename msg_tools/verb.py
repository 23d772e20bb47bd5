"""The interface of a ``msg_tools`` subcommand, for packages that add their own.

A package adds a subcommand by subclassing :class:`Verb` and naming the class in its
``setup.py``::

    entry_points={"msg_tools.verbs": ["synth = kinematic_estimator.offline.verbs:SynthVerb"]}

(ros2cli's ``ros2cli.command`` extensions work the same way.) This module imports nothing, so a
verb's module can import it at no cost.
"""

from __future__ import annotations

import argparse

__all__ = ["KNOWN_ERRORS", "VERB_GROUP", "Verb"]

VERB_GROUP = "msg_tools.verbs"
"""The entry-point group of the subcommands other packages add."""


class Verb:
    """One ``msg_tools`` subcommand (ros2cli's ``CommandExtension``, reduced to what is used here).

    ``help`` is the one line ``msg_tools --help`` shows; :meth:`add_arguments` fills the
    subcommand's parser; :meth:`main` runs it and returns the exit status. Errors derived from
    :class:`~msg_tools.errors.BagError`, or from one of :data:`KNOWN_ERRORS`, are printed by the
    command as one line, with exit status 1.
    """

    help: str = ""

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Declare the subcommand's arguments."""

    def main(self, args: argparse.Namespace) -> int:
        """Run the subcommand; returns the exit status."""
        raise NotImplementedError


#: Besides BagError, the errors a verb raises on purpose (a bad file, a bad value).
KNOWN_ERRORS: tuple[type[BaseException], ...] = (FileNotFoundError, FileExistsError, ValueError)
