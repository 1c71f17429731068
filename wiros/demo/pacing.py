"""Back-pressure for the demo's scene clock: pause simulated time while a consumer is behind, ROS-free.

Consumers (the bearing nodes, the recorder) report ``lag_s``: how far the newest input they processed lagged
their clock (simulated time) when they processed it. While the worst fresh report is over ``high_s`` the scene
clock stops (routers emit nothing, odometry waits); it runs again once every fresh report is under ``low_s``. A
consumer whose last report is older than ``stale_s`` wall seconds does not hold the clock (a node that died must
not freeze the scene), and no pause lasts longer than ``max_pause_s`` (counted as a timeout). On an idle machine
the clock never stops; on a loaded one the scene runs slower than real time instead of losing frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class PacingStats:
    pauses: int = 0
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
    _reports: dict[str, tuple[float, float]] = field(default_factory=dict)    # key -> (lag_s, wall_s)
    _paused_at: float | None = None

    def __post_init__(self) -> None:
        if not 0 < self.low_s < self.high_s:
            raise ValueError(f"pacing thresholds need 0 < low ({self.low_s}) < high ({self.high_s})")

    def report(self, key: str, lag_s: float, wall_s: float) -> None:
        """A consumer's lag report, received at monotonic wall time ``wall_s``."""
        lag = max(0.0, float(lag_s)) if lag_s == lag_s else 0.0     # NaN: nothing measured
        self._reports[key] = (lag, wall_s)
        self.stats.worst_lag_s = max(self.stats.worst_lag_s, lag)

    def worst_lag_s(self, wall_s: float) -> float:
        return self.worst(wall_s)[0]

    def worst(self, wall_s: float) -> tuple[float, str]:
        """(lag, key) of the consumer furthest behind among the fresh reports ((0, '') when none)."""
        fresh = [(lag, key) for key, (lag, t) in self._reports.items() if wall_s - t <= self.stale_s]
        return max(fresh, default=(0.0, ""))

    @property
    def paused(self) -> bool:
        return self._paused_at is not None

    def should_run(self, wall_s: float) -> bool:
        """Whether the scene clock runs now; updates the pause statistics."""
        worst = self.worst_lag_s(wall_s)
        if self._paused_at is None:
            if worst > self.high_s:
                self._paused_at = wall_s
                self.stats.pauses += 1
                return False
            return True
        if worst < self.low_s or wall_s - self._paused_at >= self.max_pause_s:
            if worst >= self.low_s:
                self.stats.timeouts += 1
            self.stats.paused_wall_s += wall_s - self._paused_at
            self._paused_at = None
            return True
        return False


__all__ = ["Pacer", "PacingStats"]
