"""The clock of a replay under control: play, pause, rate and seek (pure; `now` in seconds of
a monotonic clock, recording times in ns).

While playing, the recording time advances at ``rate`` times wall time from an anchor
(wall time, recording time) set at every change, so a change of rate or a pause never jumps
the position: ``position(now) = anchor_log + (now - anchor_wall) * rate``. Paused, the position
stays. A seek moves the anchor to the requested time (clamped to the recording) and is left
pending until the replay loop takes it (`take_seek`) and restarts reading there. At the end of
the recording the status is ``ended`` until a seek or a play from the start.
"""

from __future__ import annotations

from dataclasses import dataclass

NS = 1_000_000_000
PLAYING, PAUSED, ENDED = "playing", "paused", "ended"


@dataclass
class PlaybackClock:
    start_ns: int
    end_ns: int
    rate: float = 1.0
    status: str = PLAYING

    def __post_init__(self) -> None:
        if self.end_ns < self.start_ns:
            raise ValueError(f"end {self.end_ns} before start {self.start_ns}")
        self._check_rate(self.rate)
        self._anchor_wall: float | None = None
        self._anchor_log = self.start_ns
        self._seek: int | None = None

    @staticmethod
    def _check_rate(rate: float) -> None:
        if not 0 < rate < float("inf"):
            raise ValueError(f"rate must be above 0, got {rate}")

    def position(self, now: float) -> int:
        """The recording time at wall time now (ns)."""
        if self.status != PLAYING or self._anchor_wall is None:
            return self._anchor_log
        moved = round((now - self._anchor_wall) * self.rate * NS)
        return min(self.end_ns, self._anchor_log + max(0, moved))

    def _reanchor(self, now: float) -> None:
        self._anchor_log = self.position(now)
        self._anchor_wall = now

    def restart(self) -> None:
        """Play from the start again, the next message due at once (a looping replay)."""
        self._anchor_wall, self._anchor_log, self._seek = None, self.start_ns, None
        self.status = PLAYING

    def start(self, now: float, log_ns: int) -> None:
        """The first message to play is at log_ns: it is due now."""
        self._anchor_log, self._anchor_wall = int(log_ns), now

    def wait_s(self, log_ns: int, now: float) -> float | None:
        """Seconds until the message at log_ns is due (0: now), None while paused or ended."""
        if self.status != PLAYING:
            return None
        if self._anchor_wall is None:
            self.start(now, log_ns)
        ahead = log_ns - self.position(now)
        return max(0.0, ahead / NS / self.rate)

    def play(self, now: float) -> None:
        if self.status == ENDED:
            self.seek(self.start_ns, now)
        self._reanchor(now)
        self.status = PLAYING

    def pause(self, now: float) -> None:
        if self.status == PLAYING:
            self._reanchor(now)
            self.status = PAUSED

    def set_rate(self, rate: float, now: float) -> None:
        self._check_rate(rate)
        self._reanchor(now)
        self.rate = float(rate)

    def seek(self, log_ns: int, now: float) -> int:
        """Move to log_ns (clamped to the recording); returns the time moved to."""
        target = min(self.end_ns, max(self.start_ns, int(log_ns)))
        self._anchor_log, self._anchor_wall = target, now
        self._seek = target
        if self.status == ENDED:
            self.status = PAUSED
        return target

    def take_seek(self) -> int | None:
        """The pending seek target (once), or None."""
        target, self._seek = self._seek, None
        return target

    def end(self, now: float) -> None:
        """The last message was played."""
        self._anchor_log, self._anchor_wall = self.end_ns, now
        self.status = ENDED
