"""Back-pressure for the demo's scene clock: pause simulated time while a consumer is behind, ROS-free.

Consumers (the bearing nodes, the recorder) report ``lag_s``: how far the newest input they processed lagged
their clock (simulated time) when they processed it. While the worst fresh report is over ``high_s`` the scene
clock stops (routers emit nothing, odometry waits); it runs again once every fresh report is under ``low_s``. A
consumer whose last report is older than ``stale_s`` wall seconds does not hold the clock (a node that died must
not freeze the scene), and no pause lasts longer than ``max_pause_s`` (counted as a timeout). On an idle machine
the clock never stops; on a loaded one the scene runs slower than real time instead of losing frames.

A report can also *hold* the clock (a CSI node running a router command: scan, channel switch): the clock stops
at once and runs again when no fresh report holds it, so router commands take no scene time however long SSH
takes on this machine (holds are bounded by ``stale_s`` and ``max_pause_s`` like lags).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class PacingStats:
    pauses: int = 0
    holds: int = 0                  # pauses started by a hold (router commands)
    timeouts: int = 0
    worst_lag_s: float = 0.0
    paused_wall_s: float = 0.0


@dataclass
class Pacer:
    high_s: float = 0.5
    low_s: float = 0.15
    stale_s: float = 3.0
    max_pause_s: float = 15.0
    stats: PacingStats = field(default_factory=PacingStats)
    _reports: dict[str, tuple[float, float, bool]] = field(default_factory=dict)   # key -> (lag_s, wall_s, hold)
    _paused_at: float | None = None

    def __post_init__(self) -> None:
        if not 0 < self.low_s < self.high_s:
            raise ValueError(f"pacing thresholds need 0 < low ({self.low_s}) < high ({self.high_s})")

    def report(self, key: str, lag_s: float, wall_s: float, hold: bool = False) -> None:
        """A consumer's lag report (``hold``: it asks the clock to stop), received at monotonic wall time
        ``wall_s``."""
        lag = max(0.0, float(lag_s)) if lag_s == lag_s else 0.0     # NaN: nothing measured
        self._reports[key] = (lag, wall_s, bool(hold))
        self.stats.worst_lag_s = max(self.stats.worst_lag_s, lag)

    def worst_lag_s(self, wall_s: float) -> float:
        return self.worst(wall_s)[0]

    def worst(self, wall_s: float) -> tuple[float, str]:
        """(lag, key) of the consumer furthest behind among the fresh reports ((0, '') when none)."""
        fresh = [(lag, key) for key, (lag, t, _) in self._reports.items() if wall_s - t <= self.stale_s]
        return max(fresh, default=(0.0, ""))

    def holders(self, wall_s: float) -> list[str]:
        """The keys whose fresh report holds the clock."""
        return [key for key, (_, t, hold) in self._reports.items() if hold and wall_s - t <= self.stale_s]

    @property
    def paused(self) -> bool:
        return self._paused_at is not None

    def should_run(self, wall_s: float) -> bool:
        """Whether the scene clock runs now; updates the pause statistics."""
        worst = self.worst_lag_s(wall_s)
        held = bool(self.holders(wall_s))
        if self._paused_at is None:
            if worst > self.high_s or held:
                self._paused_at = wall_s
                self.stats.pauses += 1
                self.stats.holds += held
                return False
            return True
        if (worst < self.low_s and not held) or wall_s - self._paused_at >= self.max_pause_s:
            if worst >= self.low_s or held:
                self.stats.timeouts += 1
            self.stats.paused_wall_s += wall_s - self._paused_at
            self._paused_at = None
            return True
        return False


__all__ = ["Pacer", "PacingStats"]
