"""The estimation pipeline: contact-angle samples in, object configuration and its rates out.

One implementation, two drivers: ``estimator_node`` feeds it live messages, ``msg_tools estimate``
feeds it a bag. Per sample it

1. rejects what cannot be used (non-finite values; a stamp far older than the newest is a time
   jump backwards and resets everything),
2. pairs the right and left streams by stamp (:mod:`~kinematic_estimator.core.pairing`,
   message_filters' approximate-time semantics),
3. updates one :class:`~kinematic_estimator.core.differentiation.AngleFilter` per contact at that
   contact's own stamp (and two for a measured left-arm offset),
4. reads both filters at the pair's time -- or, with a fixed lag, at the time of the pair that is
   ``fixed_lag_s`` older -- and
5. solves eqs. 7, 11-19 (:func:`~kinematic_estimator.core.kinematics.solve`) on the estimated
   angles, rates and accelerations. Rates and accelerations of l, p3 and d therefore come from the
   paper's equations, never from differentiating l numerically.

Step 5 runs on a batch (:meth:`EstimatorPipeline.solve`), so an offline driver can solve thousands
of samples per numpy call and get the same numbers as the node.

Cost (``python -m bench.bench_offline``): the per-sample path is plain Python around the filters'
float kernels, so it avoids numpy calls per sample where it can: a sample's angle, rate and
acceleration are rows of one (3, 2) block, the fixed (parameter) arm offset is one shared,
read-only (3, 2) block for every sample, frozen records are filled without their generated
``__init__``, and the validity counters are counted per batch with numpy.
"""

from __future__ import annotations

import collections
import enum
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from kinematic_estimator.core import kinematics
from kinematic_estimator.core.config import EstimatorConfig
from kinematic_estimator.core.differentiation import AngleFilter, UpdateStatus
from kinematic_estimator.core.pairing import ApproximateTimePairer, Pair, Side

_T = TypeVar("_T")

__all__ = [
    "EstimatorPipeline",
    "FilteredSample",
    "InputEvent",
    "ObjectEstimate",
    "Side",
]


class InputEvent(enum.Enum):
    """What became of one input message (besides being queued for pairing)."""

    QUEUED = "queued"
    NONFINITE = "nonfinite"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"
    LATE = "late"
    TIME_JUMP = "time_jump"
    IGNORED = "ignored"


@dataclass(frozen=True)
class FilteredSample:
    """Both contacts' filtered state at one output time; arrays of shape (2,).

    ``warming_up`` is true while either filter has run less than the warm-up time since its
    (re)start: its angle is good, its rate and acceleration not yet.
    """

    stamp_ns: int
    theta: NDArray[np.float64]
    theta_rate: NDArray[np.float64]
    theta_accel: NDArray[np.float64]
    offset: NDArray[np.float64]
    offset_rate: NDArray[np.float64]
    offset_accel: NDArray[np.float64]
    warming_up: bool


@dataclass(frozen=True)
class ObjectEstimate:
    """One output sample: the filtered angles and everything eqs. 7, 11-19 give from them."""

    sample: FilteredSample
    solution: kinematics.KinematicsSolution

    @property
    def stamp_ns(self) -> int:
        """The measurement time this estimate is for (ns)."""
        return self.sample.stamp_ns

    @property
    def usable(self) -> bool:
        """False when no configuration number may be published (singular, non-finite, l < 0)."""
        return int(self.solution.flags) & kinematics.UNUSABLE_FLAGS == 0


@dataclass
class PipelineCounters:
    """Running totals for diagnostics; every input is accounted for in exactly one place."""

    received: list[int] = field(default_factory=lambda: [0, 0])
    rejected: collections.Counter[str] = field(default_factory=collections.Counter)
    time_jumps: int = 0
    filter_restarts: int = 0
    estimates: int = 0
    flagged: collections.Counter[str] = field(default_factory=collections.Counter)
    dropped_on_reset: int = 0


class EstimatorPipeline:
    """Stateful driver from stamped contact angles to :class:`ObjectEstimate` s."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.counters = PipelineCounters()
        self.reconfigure(config)

    @property
    def config(self) -> EstimatorConfig:
        """The configuration in use (assigning one applies it without a restart; see :meth:`reconfigure`)."""
        return self._config

    @config.setter
    def config(self, config: EstimatorConfig) -> None:
        self._config = config
        self._lag_ns = round(config.filter.fixed_lag_s * 1e9)
        self._gap_ns = config.filter.gap_s * 1e9
        self._fixed_offset = _fixed_offset(config)

    def reconfigure(self, config: EstimatorConfig) -> None:
        """Apply a new configuration; the filters, pairing and sliding reference restart."""
        self.config = config
        self._pairer: ApproximateTimePairer[tuple[float, float | None]] = ApproximateTimePairer(
            config.sync_queue_size, config.sync_slop_ns
        )
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Restart the filters, the pairing queues and the sliding reference (counters are kept)."""
        self._pairer.reset()
        self._filters = [AngleFilter(self.config.filter), AngleFilter(self.config.filter)]
        self._offset_filters = [
            AngleFilter(self.config.offset_filter),
            AngleFilter(self.config.offset_filter),
        ]
        self._live_offset = False
        self._newest_ns: int | None = None
        self._filter_start_ns: list[int | None] = [None, None]
        self._pending_ns: collections.deque[int] = collections.deque()
        self._newest_pair_ns: int | None = None
        self._reference: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    @property
    def pairing_counters(self) -> dict[str, int]:
        """The pairing stage's counters (received, paired, unpaired, duplicate, ...)."""
        return self._pairer.counters.as_dict()

    @property
    def filters(self) -> tuple[AngleFilter, AngleFilter]:
        """The right and left contact-angle filters (read-only use: diagnostics)."""
        return self._filters[0], self._filters[1]

    @property
    def uses_live_offset(self) -> bool:
        """True once an arms/left_offset sample has been received (since the last reset)."""
        return self._live_offset

    @property
    def sliding_reference(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(theta_ref, l_ref) of eq. 12, or None before the first usable sample."""
        return self._reference

    # -- inputs ----------------------------------------------------------------------------
    def add_angle(
        self, side: Side, stamp_ns: int, angle_rad: float, rate_rad_s: float | None = None
    ) -> tuple[InputEvent, list[FilteredSample]]:
        """Feed one contact-angle measurement; returns what became of it and the samples now due.

        Call :meth:`solve` on the returned samples (possibly with others) to get estimates.
        """
        self.counters.received[side] += 1
        if not math.isfinite(angle_rad) or (rate_rad_s is not None and not math.isfinite(rate_rad_s)):
            return self._reject(InputEvent.NONFINITE), []
        if not self.config.use_measured_rate:
            rate_rad_s = None
        if self._is_time_jump(stamp_ns):
            self.counters.time_jumps += 1
            self.counters.dropped_on_reset += len(self._pending_ns)
            self.reset()
            event = InputEvent.TIME_JUMP
        else:
            event = InputEvent.QUEUED
        pairs, reason = self._pairer.add(side, stamp_ns, (angle_rad, rate_rad_s))
        if reason is not None:
            return self._reject(InputEvent(reason)), []
        self._newest_ns = stamp_ns if self._newest_ns is None else max(self._newest_ns, stamp_ns)
        if not pairs:
            return event, []
        samples: list[FilteredSample] = []
        for pair in pairs:
            samples.extend(self._on_pair(pair))
        return event, samples

    def add_arm_offset(self, stamp_ns: int, x_m: float, y_m: float) -> tuple[InputEvent, list[FilteredSample]]:
        """Feed one measured left-arm offset (x_rl, y_rl) in the base frame (m).

        Ignored (and counted) with ``left_arm_offset_source: parameter``. With ``auto``, the first
        one switches from the parameter to the topic and restarts the sliding reference, since l
        jumps where the parameter and the measurement disagree. While the offset is live, a
        sample is due only once the offset is known up to its time (the offset is a third input
        of the pairing), so its samples are returned here as they become due.
        """
        if self.config.offset_source == "parameter":
            return self._reject(InputEvent.IGNORED), []
        if not (np.isfinite(x_m) and np.isfinite(y_m)):
            return self._reject(InputEvent.NONFINITE), []
        if not self._live_offset:
            self._reference = None
        statuses = [f.update(stamp_ns, v) for f, v in zip(self._offset_filters, (x_m, y_m), strict=True)]
        if statuses[0] is UpdateStatus.REJECTED_DUPLICATE:
            return self._reject(InputEvent.DUPLICATE), []
        if statuses[0] is UpdateStatus.REJECTED_OUT_OF_ORDER:
            return self._reject(InputEvent.OUT_OF_ORDER), []
        self._live_offset = True
        return InputEvent.QUEUED, self._release()

    def flush(self) -> list[FilteredSample]:
        """Emit the samples still held back by the fixed lag (end of a bag), smoothed as far as possible."""
        samples = [s for s in (self._sample_at(t) for t in self._pending_ns) if s is not None]
        self._pending_ns.clear()
        return samples

    # -- outputs ---------------------------------------------------------------------------
    def solve(self, samples: Sequence[FilteredSample]) -> list[ObjectEstimate]:
        """Eqs. 7, 11-19 for a batch of filtered samples (one numpy pass), with the sliding reference.

        The sliding reference (eq. 12) is the first usable sample since the last reset.
        """
        if not samples:
            return []
        if len(samples) == 1:
            return self._solve_one(samples[0])
        stacked = _stack(samples)
        theta_ref, l_ref = self._reference if self._reference is not None else (stacked["theta"], stacked["theta"])
        solution = kinematics.solve(
            stacked["theta"],
            stacked["theta_rate"],
            stacked["theta_accel"],
            self.config.geometry,
            theta_ref,
            l_ref,
            self.config.singularity_threshold,
            left_arm_offset_m=stacked["offset"],
            left_arm_offset_rate=stacked["offset_rate"],
            left_arm_offset_accel=stacked["offset_accel"],
        )
        if self._reference is None:
            solution = self._take_reference(stacked["theta"], solution)
        rows = _rows(solution)
        self._count_batch(solution.flags)
        return [_frozen(ObjectEstimate, sample=s, solution=row) for s, row in zip(samples, rows, strict=True)]

    def _solve_one(self, sample: FilteredSample) -> list[ObjectEstimate]:
        """The node's case: one sample, plain-float kinematics (same numbers as the batch path)."""
        theta_ref, l_ref = self._reference if self._reference is not None else (sample.theta, sample.theta)
        solution = kinematics.solve_one(
            sample.theta.tolist(),
            sample.theta_rate.tolist(),
            sample.theta_accel.tolist(),
            self.config.geometry,
            theta_ref.tolist(),
            l_ref.tolist(),
            self.config.singularity_threshold,
            left_arm_offset_m=sample.offset.tolist(),
            left_arm_offset_rate=sample.offset_rate.tolist(),
            left_arm_offset_accel=sample.offset_accel.tolist(),
        )
        if self._reference is None:
            solution = self._take_reference(sample.theta[None], _batch_of_one(solution))
            solution = solution.row(0)
        self._count_one(int(solution.flags))
        return [_frozen(ObjectEstimate, sample=sample, solution=solution)]

    # -- internals -------------------------------------------------------------------------
    def _reject(self, event: InputEvent) -> InputEvent:
        self.counters.rejected[event.value] += 1
        return event

    def _is_time_jump(self, stamp_ns: int) -> bool:
        newest = self._newest_ns
        return newest is not None and stamp_ns < newest - self.config.time_jump_threshold_ns

    def _on_pair(self, pair: Pair[tuple[float, float | None]]) -> list[FilteredSample]:
        samples: list[FilteredSample] = []
        if self._is_gap(pair.stamp_ns):
            samples.extend(self.flush())  # the lagged samples must go out before the filters restart
        right = (pair.right_stamp_ns, Side.RIGHT, pair.right)
        left = (pair.left_stamp_ns, Side.LEFT, pair.left)
        measurements = (left, right) if pair.left_stamp_ns < pair.right_stamp_ns else (right, left)  # stamp order
        for stamp_ns, side, (angle, rate) in measurements:
            status = self._filters[side].update(stamp_ns, angle, rate)
            if status is UpdateStatus.REINITIALISED:
                self._filter_start_ns[side] = stamp_ns
                self.counters.filter_restarts += 1
        self._pending_ns.append(pair.stamp_ns)
        self._newest_pair_ns = pair.stamp_ns
        samples.extend(self._release())
        return samples

    def _release(self) -> list[FilteredSample]:
        """The pending samples now due: older than the fixed lag, and covered by a live offset.

        A sample waits for the offset at most the stale timeout; then it goes out with whatever the
        offset filter knows (NaN, so unusable, if the offset is stale by then).
        """
        newest = self._newest_pair_ns
        if newest is None:
            return []
        lag_ns = self._lag_ns
        samples: list[FilteredSample] = []
        while self._pending_ns and self._pending_ns[0] <= newest - lag_ns:
            stamp_ns = self._pending_ns[0]
            if self._live_offset and not self._offset_covers(stamp_ns, newest):
                break
            sample = self._sample_at(self._pending_ns.popleft())
            if sample is not None:
                samples.append(sample)
        return samples

    def _offset_covers(self, stamp_ns: int, newest_ns: int) -> bool:
        last = self._offset_filters[0].last_stamp_ns
        waited_too_long = stamp_ns < newest_ns - self.config.stale_timeout_ns
        return waited_too_long or (last is not None and last >= stamp_ns)

    def _is_gap(self, stamp_ns: int) -> bool:
        last = self._filters[0].last_stamp_ns
        return last is not None and stamp_ns - last > self._gap_ns

    def _sample_at(self, stamp_ns: int) -> FilteredSample | None:
        right, left = self._filters
        state_r, state_l = right.state_at(stamp_ns), left.state_at(stamp_ns)
        if state_r is None or state_l is None:
            self.counters.dropped_on_reset += 1
            return None
        block = np.empty((3, 2))  # rows: angle, rate, accel; columns: right, left
        block[:, 0], block[:, 1] = state_r, state_l
        offset = self._offset_at(stamp_ns)
        start_r, start_l = self._filter_start_ns
        warmup = self.config.warmup_ns
        warming = start_r is None or stamp_ns - start_r < warmup or start_l is None or stamp_ns - start_l < warmup
        return _frozen(
            FilteredSample,
            stamp_ns=stamp_ns,
            theta=block[0],
            theta_rate=block[1],
            theta_accel=block[2],
            offset=offset[0],
            offset_rate=offset[1],
            offset_accel=offset[2],
            warming_up=warming,
        )

    def _offset_at(self, stamp_ns: int) -> NDArray[np.float64]:
        """(offset, rate, accel) rows, shape (3, 2): measured when live, else the fixed parameter.

        A live offset older than the stale timeout, or not yet known with ``source: topic``, is NaN:
        the sample is then unusable rather than computed with an offset that may be wrong. Without a
        live offset, every sample shares one read-only block.
        """
        if self._live_offset:
            last = self._offset_filters[0].last_stamp_ns
            states = [f.state_at(stamp_ns) for f in self._offset_filters]
            fresh = last is not None and stamp_ns - last <= self.config.stale_timeout_ns
            if fresh and states[0] is not None and states[1] is not None:
                return np.stack(states, axis=-1)
            return np.full((3, 2), np.nan)
        return self._fixed_offset

    def _take_reference(
        self, theta: NDArray[np.float64], solution: kinematics.KinematicsSolution
    ) -> kinematics.KinematicsSolution:
        usable = (solution.flags & kinematics.UNUSABLE_FLAGS) == 0
        if not np.any(usable):
            return solution
        first = int(np.argmax(usable))
        self._reference = (theta[first].copy(), solution.l[first].copy())
        d = kinematics.sliding_displacement(theta, solution.l, *self._reference, self.config.geometry.arm_radius_m)
        return _replace(solution, d=d)

    def _count_one(self, flags: int) -> None:
        """Count one estimate and its validity flags."""
        self.counters.estimates += 1
        if flags:
            for bit, name in _FLAGS:
                if flags & bit:
                    self.counters.flagged[name] += 1

    def _count_batch(self, flags: NDArray[np.int64]) -> None:
        """Count a batch's estimates and flags: the counts of :meth:`_count_one` per estimate, and
        new flag names entered in the order that would give (first estimate, then bit order)."""
        self.counters.estimates += len(flags)
        if not flags.any():
            return
        found = []
        for order, (bit, name) in enumerate(_FLAGS):
            hits = (flags & bit) != 0
            count = int(np.count_nonzero(hits))
            if count:
                found.append((int(np.argmax(hits)), order, name, count))
        for _first, _order, name, count in sorted(found):
            self.counters.flagged[name] += count


_ARRAY_FIELDS = ("theta", "theta_rate", "theta_accel", "offset", "offset_rate", "offset_accel")
_OFFSET_FIELDS = ("offset", "offset_rate", "offset_accel")
#: (bit, counter name) of every validity flag, in the enum's order.
_FLAGS = tuple((int(flag), str(flag.name).lower()) for flag in kinematics.Validity if flag)
_new = object.__new__


def _frozen(cls: type[_T], fields: Iterable[tuple[str, object]] = (), /, **named: object) -> _T:
    """``cls(**fields, **named)`` for a frozen dataclass without ``__post_init__``; every field given.

    Fills the instance's ``__dict__`` at once instead of one ``object.__setattr__`` per field (the
    generated ``__init__`` of a frozen dataclass): the same object, 4-5x faster to make.
    """
    obj = _new(cls)
    obj.__dict__.update(fields, **named)
    return obj


def _fixed_offset(config: EstimatorConfig) -> NDArray[np.float64]:
    """The (offset, rate, accel) block, shape (3, 2), of samples without a live offset: read-only, shared.

    The parameter's offset with zero rate and acceleration, or NaN with ``source: topic`` (not known yet).
    """
    if config.offset_source == "topic":
        block = np.full((3, 2), np.nan)
    else:
        block = np.zeros((3, 2))
        block[0] = config.geometry.left_arm_offset_m
    block.flags.writeable = False
    return block


def _stack(samples: Sequence[FilteredSample]) -> dict[str, NDArray[np.float64]]:
    """The samples' arrays stacked, shape (N, 2) each; offsets shared by every sample stay (2,) (broadcast)."""
    stacked = {name: np.array([getattr(s, name) for s in samples]) for name in _ARRAY_FIELDS[:3]}
    first = samples[0]
    shared = all(s.offset is first.offset for s in samples) and all(
        s.offset_rate is first.offset_rate and s.offset_accel is first.offset_accel for s in samples
    )
    for name in _OFFSET_FIELDS:
        stacked[name] = getattr(first, name) if shared else np.array([getattr(s, name) for s in samples])
    return stacked


def _rows(solution: kinematics.KinematicsSolution) -> list[kinematics.KinematicsSolution]:
    """Every sample of a batch solution as its own solution (rows of the batch's arrays: views, scalars)."""
    names = tuple(vars(solution))
    columns = [list(v) for v in vars(solution).values()]
    solution_type = kinematics.KinematicsSolution
    return [_frozen(solution_type, zip(names, row, strict=True)) for row in zip(*columns, strict=True)]


def _batch_of_one(solution: kinematics.KinematicsSolution) -> kinematics.KinematicsSolution:
    return kinematics.KinematicsSolution(**{k: np.asarray(v)[None] for k, v in vars(solution).items()})


def _replace(solution: kinematics.KinematicsSolution, **changes: NDArray[np.float64]) -> kinematics.KinematicsSolution:
    return kinematics.KinematicsSolution(**(vars(solution) | changes))
