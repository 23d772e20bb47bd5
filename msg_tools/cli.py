"""The ``msg_tools`` command (also ``ros2 run kinematic_estimator msg_tools``).

Its own subcommands are generic::

    msg_tools info BAG
    msg_tools echo BAG|TOPIC [--topic T] [--field a.b] [--csv] [--once]
    msg_tools record OUT_BAG TOPIC... [--duration S] [--count N]

Further subcommands come from installed packages, found the way ``ros2cli`` finds its
``ros2cli.command`` extensions: every entry point of the group ``msg_tools.verbs``
(:data:`msg_tools.verb.VERB_GROUP`) names a :class:`msg_tools.verb.Verb` subclass, and the entry
point's name is the subcommand. ``kinematic_estimator`` registers ``synth``, ``estimate``, ``evaluate`` and ``plot``
there (its ``setup.py``); this module never imports it. A verb that cannot be loaded is left out
with a one-line warning.

Errors (a missing or damaged bag, a bad parameter file) print one line on stderr and exit 1 --
``info`` too, after listing what is intact, when opening found a data section truncated or
corrupt; a bag warning prints as one ``msg_tools CMD: warning: ...`` line. Usage errors exit 2.
Each subcommand imports only what it needs (rclpy nodes only for the live ones).
"""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from importlib.metadata import entry_points
from pathlib import Path

from msg_tools.verb import KNOWN_ERRORS, VERB_GROUP, Verb

__all__ = ["main", "verbs"]


class _Info(Verb):
    help = "topics, types, counts, duration (like ros2 bag info)"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("bag")

    def main(self, args: argparse.Namespace) -> int:
        from msg_tools.bag import bag_info, format_info
        from msg_tools.errors import BagError

        info = bag_info(args.bag)
        print(format_info(info))
        if info.damage:  # what is intact is listed above; the bag is still damaged
            raise BagError("; ".join(info.damage))
        return 0


_TOPIC_NAME = re.compile(r"^~?/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")


class _Echo(Verb):
    help = "print messages as YAML (like ros2 topic echo), from a bag or a live topic"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("target", help="a bag (directory or .mcap) or a live topic name")
        parser.add_argument("--topic", help="bag only: the topic to print (default: all)")
        parser.add_argument("--field", help="print only this field, e.g. header.stamp")
        parser.add_argument("--csv", action="store_true", help="one comma-separated line per message")
        parser.add_argument("--once", action="store_true", help="print the first message and exit")
        parser.add_argument("--timeout", type=float, default=10.0, help="live only: wait this long for the topic (s)")

    def main(self, args: argparse.Namespace) -> int:
        # an existing path is a bag; so is what cannot be a topic name (a mistyped bag.mcap, ./run)
        if Path(args.target).exists() or not _TOPIC_NAME.match(args.target):
            from msg_tools.echo import echo_bag

            return echo_bag(args.target, args.topic, args.field, args.csv, args.once)
        from msg_tools.live import echo_topic

        return echo_topic(args.target, args.field, args.csv, args.once, args.timeout)


class _Record(Verb):
    help = "record live topics into a bag (serialised, as received)"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("out_bag")
        parser.add_argument("topics", nargs="+")
        parser.add_argument("--duration", type=float, help="stop after this long (s)")
        parser.add_argument("--count", type=int, help="stop after this many messages in all")
        parser.add_argument("--overwrite", action="store_true")

    def main(self, args: argparse.Namespace) -> int:
        from msg_tools.live import record

        return record(args.out_bag, args.topics, duration_s=args.duration, count=args.count, overwrite=args.overwrite)


_BUILTIN: dict[str, type[Verb]] = {"info": _Info, "echo": _Echo, "record": _Record}


def verbs() -> Iterator[tuple[str, Verb]]:
    """(name, verb) of every subcommand: the built-in ones, then those of :data:`VERB_GROUP` by name."""
    for name, cls in _BUILTIN.items():
        yield name, cls()
    seen = set(_BUILTIN)
    for entry in sorted(entry_points(group=VERB_GROUP), key=lambda e: e.name):
        if entry.name in seen:
            continue  # the first distribution on the path that provides a name wins
        try:
            cls = entry.load()
            verb = cls()
            if not isinstance(verb, Verb):
                raise TypeError(f"{entry.value} is not a msg_tools.cli.Verb")
        except Exception as exc:  # a broken extension must not take the other verbs with it
            print(f"msg_tools: warning: cannot load verb {entry.name!r} ({entry.value}): {exc}", file=sys.stderr)
            continue
        seen.add(entry.name)
        yield entry.name, verb


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="msg_tools", description="Bags, synthetic data and offline estimation.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, verb in verbs():
        verb_parser = sub.add_parser(name, help=verb.help)
        verb.add_arguments(verb_parser)
        verb_parser.set_defaults(func=verb.main)
    return parser


def _known_errors() -> tuple[type[BaseException], ...]:
    from msg_tools.errors import BagError

    return (BagError, *KNOWN_ERRORS)


def _show_bag_warnings(command: str) -> Callable[..., None]:
    """A ``warnings.showwarning`` that prints a BagWarning as one line (no source line quoted)."""
    from msg_tools.errors import BagWarning, one_line

    previous = warnings.showwarning

    def show(message: Warning | str, category: type[Warning], *args: object, **kwargs: object) -> None:
        if issubclass(category, BagWarning):
            print(f"msg_tools {command}: warning: {one_line(Exception(message))}", file=sys.stderr)
        else:
            previous(message, category, *args, **kwargs)  # type: ignore[arg-type]

    return show


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; returns the process exit status."""
    args = _parser().parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    with warnings.catch_warnings():
        warnings.showwarning = _show_bag_warnings(args.command)
        try:
            return func(args)
        except KeyboardInterrupt:
            return 130
        except _known_errors() as exc:
            from msg_tools.errors import one_line

            print(f"msg_tools {args.command}: error: {one_line(exc)}", file=sys.stderr)
            return 1


if __name__ == "__main__":
    sys.exit(main())
