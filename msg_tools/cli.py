"""The ``msg_tools`` command (also ``ros2 run kinematic_estimator msg_tools``).

Subcommands::

    msg_tools synth OUT_BAG [--scenario FILE] [--params FILE] [--rate HZ] [--duration S] [--noise RAD] ...
    msg_tools info BAG
    msg_tools echo BAG|TOPIC [--topic T] [--field a.b] [--csv] [--once]
    msg_tools record OUT_BAG TOPIC... [--duration S] [--count N]
    msg_tools estimate IN_BAG OUT_BAG [--params FILE] [--offline]
    msg_tools evaluate BAG
    msg_tools plot BAG -o FIG.png [--kind acceleration|velocity|position]

Errors (a missing or damaged bag, a bad parameter file) print one line on stderr and exit 1 --
``info`` too, after listing what is intact, when opening found a data section truncated or
corrupt; a bag warning prints as one ``msg_tools CMD: warning: ...`` line. Usage errors exit 2.
Each subcommand imports only what it needs (matplotlib only for ``plot``, rclpy nodes only for
the live ones).
"""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["main"]

_SHARE_CONFIG = Path(__file__).resolve().parents[1] / "config"


def _default_config_file(name: str) -> Path:
    """config/NAME from the source tree, else from the installed share/kinematic_estimator/config."""
    if (_SHARE_CONFIG / name).is_file():
        return _SHARE_CONFIG / name
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("kinematic_estimator")) / "config" / name
    except (ImportError, LookupError):
        return Path(sys.prefix) / "share" / "kinematic_estimator" / "config" / name


def _load_config(params: str | None):  # -> EstimatorConfig
    from kinematic_estimator.core.config import estimator_config, load_parameter_file

    return estimator_config(load_parameter_file(params or _default_config_file("estimator.yaml")))


def _cmd_synth(args: argparse.Namespace) -> int:
    import dataclasses

    from msg_tools.synth import load_scenario, write_bag

    scenario = load_scenario(args.scenario or _default_config_file("scenario.yaml"))
    overrides = {
        "rate_hz": args.rate,
        "duration_s": args.duration,
        "noise_rad": args.noise,
        "seed": args.seed,
        "jitter_s": args.jitter,
        "input_mode": args.input_mode,
    }
    scenario = dataclasses.replace(scenario, **{k: v for k, v in overrides.items() if v is not None})
    if args.moving_arms:
        from msg_tools.synth import SineTerm

        moving = ((SineTerm(0.05, 0.3),), (SineTerm(0.03, 0.2, 0.7),))
        scenario = dataclasses.replace(scenario, offset_accel_terms=moving)
    count = write_bag(args.out_bag, scenario, _load_config(args.params), overwrite=args.overwrite)
    print(
        f"wrote {args.out_bag}: {count} samples per sensor at {scenario.rate_hz:g} Hz, noise {scenario.noise_rad:g} rad"
    )
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from msg_tools.bag import bag_info, format_info
    from msg_tools.errors import BagError

    info = bag_info(args.bag)
    print(format_info(info))
    if info.damage:  # what is intact is listed above; the bag is still damaged
        raise BagError("; ".join(info.damage))
    return 0


_TOPIC_NAME = re.compile(r"^~?/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")


def _cmd_echo(args: argparse.Namespace) -> int:
    # an existing path is a bag; so is what cannot be a topic name (a mistyped bag.mcap, ./run)
    if Path(args.target).exists() or not _TOPIC_NAME.match(args.target):
        from msg_tools.echo import echo_bag

        return echo_bag(args.target, args.topic, args.field, args.csv, args.once)
    from msg_tools.live import echo_topic

    return echo_topic(args.target, args.field, args.csv, args.once, args.timeout)


def _cmd_record(args: argparse.Namespace) -> int:
    from msg_tools.live import record

    return record(args.out_bag, args.topics, duration_s=args.duration, count=args.count, overwrite=args.overwrite)


def _cmd_estimate(args: argparse.Namespace) -> int:
    from msg_tools.estimate import estimate_bag, terminal_progress

    summary = estimate_bag(
        args.in_bag,
        args.out_bag,
        _load_config(args.params),
        offline=args.offline,
        overwrite=args.overwrite,
        progress=terminal_progress,
    )
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    mode = "offline (RTS smoother)" if args.offline else "online (causal filter)"
    print(
        f"{mode}: {summary.inputs} tactile messages -> {summary.estimates} estimates, "
        f"{summary.published} published to {args.out_bag}"
    )
    if summary.rejected:
        print("rejected: " + ", ".join(f"{k} {v}" for k, v in sorted(summary.rejected.items())))
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from msg_tools.evaluate import evaluate_bag, format_table

    print(format_table(evaluate_bag(args.bag, skip_s=args.skip)))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from msg_tools.plot import plot_bag

    plot_bag(args.bag, args.output, kind=args.kind)
    print(f"wrote {args.output}")
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="msg_tools", description="Bags, synthetic data and offline estimation.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("synth", help="synthesise the paper's scenario as a bag, with ground truth")
    p.add_argument("out_bag")
    p.add_argument("--scenario", help="scenario YAML (default: config/scenario.yaml)")
    p.add_argument("--params", help="estimator parameter file for the geometry (default: config/estimator.yaml)")
    p.add_argument("--rate", type=float, help="sample rate (Hz)")
    p.add_argument("--duration", type=float, help="duration (s)")
    p.add_argument("--noise", type=float, help="Gaussian noise on the angles, std (rad)")
    p.add_argument("--seed", type=int, help="noise seed")
    p.add_argument("--jitter", type=float, help="uniform stamp jitter per sensor, +- (s)")
    p.add_argument("--input-mode", choices=("angle", "point"), help="JointState angles or PointStamped contacts")
    p.add_argument("--moving-arms", action="store_true", help="move the left arm (publishes arms/left_offset)")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("info", help="topics, types, counts, duration (like ros2 bag info)")
    p.add_argument("bag")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("echo", help="print messages as YAML (like ros2 topic echo), from a bag or a live topic")
    p.add_argument("target", help="a bag (directory or .mcap) or a live topic name")
    p.add_argument("--topic", help="bag only: the topic to print (default: all)")
    p.add_argument("--field", help="print only this field, e.g. header.stamp")
    p.add_argument("--csv", action="store_true", help="one comma-separated line per message")
    p.add_argument("--once", action="store_true", help="print the first message and exit")
    p.add_argument("--timeout", type=float, default=10.0, help="live only: wait this long for the topic (s)")
    p.set_defaults(func=_cmd_echo)

    p = sub.add_parser("record", help="record live topics into a bag (serialised, as received)")
    p.add_argument("out_bag")
    p.add_argument("topics", nargs="+")
    p.add_argument("--duration", type=float, help="stop after this long (s)")
    p.add_argument("--count", type=int, help="stop after this many messages in all")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_cmd_record)

    p = sub.add_parser("estimate", help="run the estimator on a bag, without DDS")
    p.add_argument("in_bag")
    p.add_argument("out_bag")
    p.add_argument("--params", help="estimator parameter file (default: config/estimator.yaml)")
    p.add_argument("--offline", action="store_true", help="non-causal RTS smoother instead of the online filter")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_cmd_estimate)

    p = sub.add_parser("evaluate", help="RMS and max error of the estimates against the ground truth in a bag")
    p.add_argument("bag")
    p.add_argument("--skip", type=float, default=0.0, help="ignore the first SKIP seconds (filter transient)")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("plot", help="the paper's Fig. 4 from a bag of estimator outputs")
    p.add_argument("bag")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--kind", choices=("acceleration", "velocity", "position"), default="acceleration")
    p.set_defaults(func=_cmd_plot)
    return parser


def _known_errors() -> tuple[type[BaseException], ...]:
    from kinematic_estimator.core.config import ParameterFileError
    from msg_tools.errors import BagError

    return (BagError, ParameterFileError, FileNotFoundError, FileExistsError, ValueError)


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
