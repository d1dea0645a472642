"""Header clocks: a sensor stamping on its own clock, put on the reference stream's clock.

Every stream's stamps are its messages' header stamps (``bag.stamp_of``; the lidar's, its
scans' latest point times), and a sensor may stamp on a clock of its own: a lidar without PTP
sync, a camera driver stamping with its boot time. The bag's log time (when the recorder
received a message) is one clock for all topics, so each stream's offset

    offset = stamp - log time   (s; the clock offset, less the transport latency)

tells the clocks apart. ``StreamClock`` estimates it per stream: the median over its first
``ESTIMATE_MESSAGES`` messages decides the stream's shift (the passes stream the bags, and
the stamps are used as they are read); the offsets of all its messages are kept and checked
when the stream ends (``StreamClock.check``).

The reference is the profile's ``clock.reference`` stream (default the IMU, read in the first
pass, before the lidar and the camera); a bag without that topic is referenced to its log
time (offset 0). A stream whose offset differs from the reference's by more than
``clock.max_offset_s`` (default 1 s) is shifted by that difference onto the reference clock,
with a ``ClockOffsetWarning`` naming the file, the topic and the offset; streams within it
keep their stamps as recorded. The shift also takes away the stream's latency difference to
the reference (tens of ms for a lidar), which cannot be told apart from a clock offset. A
stream whose offsets spread over more than ``clock.max_offset_s`` (5th to 95th percentile: a
drifting or jumping clock) is a ``ClockError`` naming the file, the topic and the offsets.
Header-less messages are stamped with their log time (offset 0). ``quality.input.clock``
records the reference and, per topic, the offset, its spread and the shift applied.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Iterator
from itertools import islice
from pathlib import Path
from typing import TypeVar

import numpy as np

from forestdata.errors import UserError

#: the first messages of a stream whose median offset decides its shift (1 s of a 10 Hz lidar)
ESTIMATE_MESSAGES = 10
#: the percentiles whose difference is a stream's spread: isolated stamps do not count
SPREAD_PERCENTILES = (5.0, 95.0)

T = TypeVar("T")


class ClockError(UserError, RuntimeError):
    """A stream's header clock drifts or jumps against the log time; the message says where."""


class ClockOffsetWarning(UserWarning):
    """A stream's header stamps were shifted onto the reference clock."""


class StreamClock:
    """One stream's header clock: its offsets ``stamp - log time`` (s), the estimate that
    decides its shift, and the shift (s) that puts its stamps on the reference clock.

    ``reference_offset``: the reference stream's estimated offset (s; 0: the log time);
    ``max_offset``: ``clock.max_offset_s``; ``source``, ``topic``, ``role``: for messages.
    """

    def __init__(
        self, source: Path, topic: str, role: str, reference_offset: float, max_offset: float
    ) -> None:
        self.source, self.topic, self.role = source, topic, role
        self.reference_offset, self.max_offset = reference_offset, max_offset
        self.log_times: list[float] = []  # s, per message in log order
        self.offsets: list[float] = []  # s, stamp - log time, per message
        self.shift = 0.0  # s, added to the stream's stamps (0 until decided)

    def record(self, log_time: float, stamp: float) -> None:
        """One message's log time and stamp (s)."""
        self.log_times.append(log_time)
        self.offsets.append(stamp - log_time)

    @property
    def estimate(self) -> float:
        """The median offset (s) of the first ``ESTIMATE_MESSAGES`` messages (0: none)."""
        first = self.offsets[:ESTIMATE_MESSAGES]
        return float(np.median(first)) if first else 0.0

    def decide(self) -> float:
        """The shift (s) onto the reference clock, from the messages recorded so far: minus
        the difference of the offsets when over ``max_offset``, else 0; warns when it shifts."""
        difference = self.estimate - self.reference_offset
        far = bool(self.offsets) and abs(difference) > self.max_offset  # no messages: no shift
        self.shift = -difference if far else 0.0
        if self.shift:
            warnings.warn(
                f"{self.source}: topic {self.topic} ({self.role}): header stamps "
                f"{self.estimate:+.3f} s from the log time, {difference:+.3f} s from the "
                f"reference clock's (more than clock.max_offset_s = {self.max_offset:g} s): "
                f"a sensor on its own clock; its stamps are shifted by {self.shift:+.3f} s",
                ClockOffsetWarning,
                stacklevel=2,
            )
        return self.shift

    def align(
        self,
        items: Iterable[T],
        log_time: Callable[[T], float],
        stamp: Callable[[T], float],
        shifted: Callable[[T, float], T],
    ) -> Iterator[T]:
        """The items of a stream with their stamps on the reference clock: the first
        ``ESTIMATE_MESSAGES`` are read ahead to decide the shift, then every item is given
        as ``shifted(item, shift)`` (the item itself when the shift is 0), its offset
        recorded. Call ``check`` once the stream is read."""
        stream = iter(items)
        ahead = list(islice(stream, ESTIMATE_MESSAGES))
        for item in ahead:
            self.record(log_time(item), stamp(item))
        self.decide()
        for item in ahead:
            yield shifted(item, self.shift) if self.shift else item
        for item in stream:
            self.record(log_time(item), stamp(item))
            yield shifted(item, self.shift) if self.shift else item

    def spread(self) -> tuple[float, float]:
        """The 5th and 95th percentiles of the offsets (s)."""
        lo, hi = np.percentile(self.offsets, SPREAD_PERCENTILES)
        return float(lo), float(hi)

    def check(self) -> None:
        """``ClockError`` when the offsets spread over more than ``max_offset`` s."""
        if len(self.offsets) < 2:
            return
        lo, hi = self.spread()
        if hi - lo > self.max_offset:
            # the first message at least half the spread from the first offset (there is one)
            away = np.abs(np.asarray(self.offsets) - self.estimate) >= 0.5 * (hi - lo)
            k = int(np.argmax(away))
            raise ClockError(
                f"{self.source}: topic {self.topic} ({self.role}): header stamps - log time "
                f"go from {lo:+.3f} s to {hi:+.3f} s (5th to 95th percentile; first "
                f"{self.estimate:+.3f} s, {self.offsets[k]:+.3f} s at "
                f"{self.log_times[k] - self.log_times[0]:.1f} s into the topic): a spread over "
                f"clock.max_offset_s = {self.max_offset:g} s, a drifting or jumping sensor "
                "clock, which one shift cannot align; fix the sensor's time sync, or convert "
                "the part before it with --max-seconds"
            )

    def summary(self) -> dict:
        """What ``quality.input.clock.topics`` records of the stream (s)."""
        if not self.offsets:
            return {"role": self.role, "messages": 0}
        lo, hi = self.spread()
        return {
            "role": self.role,
            "messages": len(self.offsets),
            "offset_s": round(float(np.median(self.offsets)), 4) + 0.0,  # no -0.0
            "spread_s": round(hi - lo, 4) + 0.0,
            "shift_s": round(self.shift, 4) + 0.0,
        }
