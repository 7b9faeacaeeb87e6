"""What a conversion did: warnings (errors under ``strict``) and a per-kind frame summary.

Every converter takes a :class:`ConvertLog`, calls :meth:`ConvertLog.warn` when a whole kind
of ground truth (depth, pose, intrinsics) the layout can provide is missing, and counts what
each written frame carries with :meth:`ConvertLog.frame`. The summary lines say, per output
stream, how many frames have an image, depth, a pose and intrinsics.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from memix_stream.convert.common import ConvertError

KINDS = ("image", "depth", "pose", "intrinsics")


@dataclasses.dataclass
class StreamTally:
    """Per-kind frame counts of one written stream."""

    out: Path
    frames: int = 0
    counts: dict[str, int] = dataclasses.field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    notes: list[str] = dataclasses.field(default_factory=list)

    def line(self) -> str:
        have = ", ".join(f"{k} {self.counts[k]}/{self.frames}" for k in KINDS)
        extra = f" ({'; '.join(self.notes)})" if self.notes else ""
        return f"{self.out}: {self.frames} frames: {have}{extra}"


class ConvertLog:
    """Collects warnings and per-stream frame counts of one conversion.

    Args:
        strict: raise :class:`ConvertError` at the first warning instead of recording it
            (the message ends with ``(--strict)``), for scripted use.
    """

    def __init__(self, strict: bool = False):
        self.strict = strict
        self.warnings: list[str] = []
        self.streams: list[StreamTally] = []

    def warn(self, message: str) -> None:
        """Record ``message`` (one line naming the file looked for); under ``strict``, raise."""
        if self.strict:
            raise ConvertError(f"{message} (--strict)")
        self.warnings.append(message)

    def start(self, out: str | Path) -> StreamTally:
        """Begin counting the frames of the stream written to ``out``."""
        tally = StreamTally(Path(out))
        self.streams.append(tally)
        return tally

    def frame(self, *, depth: bool, pose: bool, intrinsics: bool) -> None:
        """Count one written frame (it always has an image) of the current stream."""
        tally = self.streams[-1]
        tally.frames += 1
        for kind, has in zip(KINDS, (True, depth, pose, intrinsics)):
            tally.counts[kind] += bool(has)

    def note(self, text: str) -> None:
        """Add a remark to the current stream's summary line (e.g. how K was fitted)."""
        self.streams[-1].notes.append(text)

    @property
    def frames(self) -> int:
        """Frames written over all streams."""
        return sum(s.frames for s in self.streams)

    def summary(self) -> list[str]:
        """One line per written stream: frame count and how many frames have each kind."""
        return [s.line() for s in self.streams]
