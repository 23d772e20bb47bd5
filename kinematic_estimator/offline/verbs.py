"""The estimator's ``msg_tools`` subcommands: ``synth``, ``estimate``, ``evaluate``, ``plot``.

``setup.py`` registers each class here in the entry-point group ``msg_tools.verbs``
(:data:`msg_tools.verb.VERB_GROUP`), so the generic ``msg_tools`` command offers them once this
package is installed (pip or colcon), without importing the estimator itself::

    msg_tools synth OUT_BAG [--scenario FILE] [--params FILE] [--rate HZ] [--duration S] [--noise RAD] ...
    msg_tools estimate IN_BAG OUT_BAG [--params FILE] [--offline]
    msg_tools estimate IN_BAG_OR_FOLDER [...] OUT_FOLDER [--jobs N] [--params FILE] [--offline]
    msg_tools evaluate BAG [--skip S]
    msg_tools plot BAG -o FIG.png [--kind acceleration|velocity|position]

The default parameter and scenario files are the package's own
(:func:`~kinematic_estimator.share.config_file`). Each verb imports what it needs when it runs
(matplotlib only for ``plot``), so listing the verbs stays cheap.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kinematic_estimator.core.config import INPUT_MODES
from msg_tools.verb import Verb

__all__ = ["EstimateVerb", "EvaluateVerb", "PlotVerb", "SynthVerb"]


def _load_config(params: str | None):  # -> EstimatorConfig
    from kinematic_estimator.core.config import estimator_config, load_parameter_file
    from kinematic_estimator.share import config_file

    return estimator_config(load_parameter_file(params or config_file("estimator.yaml")))


class SynthVerb(Verb):
    """``msg_tools synth``: the paper's scenario (or a scenario file) as a bag, with exact ground truth."""

    help = "synthesise the paper's scenario as a bag, with ground truth"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("out_bag")
        parser.add_argument("--scenario", help="scenario YAML (default: config/scenario.yaml)")
        parser.add_argument(
            "--params", help="estimator parameter file for the geometry (default: config/estimator.yaml)"
        )
        parser.add_argument("--rate", type=float, help="sample rate (Hz)")
        parser.add_argument("--duration", type=float, help="duration (s)")
        parser.add_argument("--noise", type=float, help="Gaussian noise on the angles, std (rad)")
        parser.add_argument("--seed", type=int, help="noise seed")
        parser.add_argument("--jitter", type=float, help="uniform stamp jitter per sensor, +- (s)")
        parser.add_argument("--input-mode", choices=INPUT_MODES, help="JointState angles or PointStamped contacts")
        parser.add_argument("--moving-arms", action="store_true", help="move the left arm (publishes arms/left_offset)")
        parser.add_argument("--overwrite", action="store_true")

    def main(self, args: argparse.Namespace) -> int:
        import dataclasses

        from kinematic_estimator.offline.synth import SineTerm, load_scenario, write_bag
        from kinematic_estimator.share import config_file

        scenario = load_scenario(args.scenario or config_file("scenario.yaml"))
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
            moving = ((SineTerm(0.05, 0.3),), (SineTerm(0.03, 0.2, 0.7),))
            scenario = dataclasses.replace(scenario, offset_accel_terms=moving)
        count = write_bag(args.out_bag, scenario, _load_config(args.params), overwrite=args.overwrite)
        print(
            f"wrote {args.out_bag}: {count} samples per sensor at {scenario.rate_hz:g} Hz, "
            f"noise {scenario.noise_rad:g} rad"
        )
        return 0


class EstimateVerb(Verb):
    """``msg_tools estimate``: the node's pipeline over a bag, its outputs into another; or over many
    bags (several, or folders of them) into an output folder, in parallel."""

    help = "run the estimator on a bag (or many, in parallel), without DDS"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.usage = (
            "msg_tools estimate [options] IN_BAG OUT_BAG\n"
            "       msg_tools estimate [options] IN_BAG_OR_FOLDER [...] OUT_FOLDER\n"
            "       msg_tools estimate [options] IN_BAG_OR_FOLDER [...] -o OUT_FOLDER"
        )
        parser.add_argument(
            "paths",
            nargs="+",
            metavar="PATH",
            help="IN_BAG OUT_BAG; or bags and folders of bags, then the output folder (or give it with -o)",
        )
        parser.add_argument("-o", "--output-dir", help="output folder: every bag into OUT_FOLDER/<its name>")
        parser.add_argument("-j", "--jobs", type=int, help="bags estimated at once (default: one per core)")
        parser.add_argument("--params", help="estimator parameter file (default: config/estimator.yaml)")
        parser.add_argument(
            "--offline", action="store_true", help="non-causal RTS smoother instead of the online filter"
        )
        parser.add_argument("--overwrite", action="store_true")

    def main(self, args: argparse.Namespace) -> int:
        from kinematic_estimator.offline.many import is_bag

        paths = list(args.paths)
        if args.jobs is not None and args.jobs < 1:
            raise ValueError(f"--jobs must be at least 1, got {args.jobs}")
        if args.output_dir is None and len(paths) < 2:
            raise ValueError("estimate needs an output: IN_BAG OUT_BAG, or an output folder (last, or -o)")
        if args.output_dir is None and len(paths) == 2 and is_bag(Path(paths[0])):
            return self._one(args, paths[0], paths[1])
        out_dir = Path(args.output_dir) if args.output_dir is not None else Path(paths.pop())
        return self._many(args, paths, out_dir)

    def _one(self, args: argparse.Namespace, in_bag: str, out_bag: str) -> int:
        from kinematic_estimator.offline.estimate import estimate_bag
        from kinematic_estimator.offline.progress import TerminalProgress

        progress = TerminalProgress(sys.stderr)
        try:
            summary = estimate_bag(
                in_bag,
                out_bag,
                _load_config(args.params),
                offline=args.offline,
                overwrite=args.overwrite,
                progress=progress,
            )
        finally:
            progress.close()
        mode = "offline (RTS smoother)" if args.offline else "online (causal filter)"
        print(
            f"{mode}: {summary.inputs} tactile messages -> {summary.estimates} estimates, "
            f"{summary.published} published to {out_bag}"
        )
        if summary.rejected:
            print("rejected: " + ", ".join(f"{k} {v}" for k, v in sorted(summary.rejected.items())))
        for line in summary.tuning:
            print(f"tuning {line}")
        return 0

    def _many(self, args: argparse.Namespace, inputs: list[str], out_dir: Path) -> int:
        import warnings

        from kinematic_estimator.offline.many import Outcome, bags_in, estimate_many
        from kinematic_estimator.offline.progress import TerminalProgress
        from msg_tools.errors import BagWarning

        bags = bags_in(inputs)
        progress = TerminalProgress(sys.stderr)

        def said(outcome: Outcome) -> None:
            progress.close()
            for text in outcome.warnings:
                warnings.warn(f"{outcome.in_bag}: {text}", BagWarning, stacklevel=2)
            if outcome.error is not None:
                print(f"msg_tools estimate: error: {outcome.in_bag}: {outcome.error}", file=sys.stderr)
                return
            s = outcome.summary
            rejected = ", ".join(f"{k} {v}" for k, v in sorted(s.rejected.items()))
            print(
                f"{outcome.in_bag} -> {outcome.out_bag}: {s.inputs} tactile messages -> {s.estimates} estimates, "
                f"{s.published} published ({outcome.seconds:.1f} s){'; rejected: ' + rejected if rejected else ''}",
                flush=True,
            )

        try:
            outcomes = estimate_many(
                bags, out_dir, _load_config(args.params), args.offline, args.overwrite, args.jobs, progress, said
            )
        finally:
            progress.close()
        failed = sum(o.error is not None for o in outcomes)
        mode = "offline (RTS smoother)" if args.offline else "online (causal filter)"
        print(f"{mode}: {len(outcomes) - failed} of {len(outcomes)} bags estimated into {out_dir}")
        return 1 if failed else 0


class EvaluateVerb(Verb):
    """``msg_tools evaluate``: the error table of a bag holding estimates and ground truth."""

    help = "RMS and max error of the estimates against the ground truth in a bag"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("bag")
        parser.add_argument("--skip", type=float, default=0.0, help="ignore the first SKIP seconds (filter transient)")

    def main(self, args: argparse.Namespace) -> int:
        from kinematic_estimator.offline.evaluate import evaluate_bag, format_table

        print(format_table(evaluate_bag(args.bag, skip_s=args.skip)))
        return 0


class PlotVerb(Verb):
    """``msg_tools plot``: the paper's Fig. 4 drawn from a bag."""

    help = "the paper's Fig. 4 from a bag of estimator outputs"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("bag")
        parser.add_argument("-o", "--output", required=True)
        parser.add_argument("--kind", choices=("acceleration", "velocity", "position"), default="acceleration")

    def main(self, args: argparse.Namespace) -> int:
        from kinematic_estimator.offline.plot import plot_bag

        plot_bag(args.bag, args.output, kind=args.kind)
        print(f"wrote {args.output}")
        return 0
