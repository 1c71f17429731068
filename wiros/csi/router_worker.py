"""Running router operations robustly: :func:`with_retries` retries the transient
:class:`~wiros.csi.errors.RouterError` kinds (unreachable, dropped connection, timeout) with bounded exponential
backoff and jitter, and :class:`RouterWorker` runs operations one at a time on a background thread, each with it.
"""

from __future__ import annotations

import queue
import random
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Callable, TypeVar

from wiros.csi.errors import TRANSIENT_ERRORS, RouterError
from wiros.csi.router import RouterClient
from wiros.errors import ParameterError

T = TypeVar("T")


@dataclass(frozen=True)
class RetryPolicy:
    """Bounded exponential backoff: delay_k = min(max_delay, base * 2^k) * (1 + jitter * U[-1, 1])."""

    attempts: int = 5
    base_delay_s: float = 0.5
    max_delay_s: float = 10.0
    jitter: float = 0.3

    def delay_s(self, attempt: int, rng: Callable[[], float] = random.random) -> float:
        d = min(self.max_delay_s, self.base_delay_s * (2 ** attempt))
        return max(0.0, d * (1.0 + self.jitter * (2.0 * rng() - 1.0)))


def with_retries(fn: Callable[[], T], policy: RetryPolicy = RetryPolicy(), *, client: RouterClient | None = None,
                 sleep: Callable[[float], object] = time.sleep,
                 on_retry: Callable[[int, RouterError, float], None] | None = None,
                 should_stop: Callable[[], bool] = lambda: False,
                 rng: Callable[[], float] = random.random) -> T:
    """Call ``fn``; on a transient :class:`RouterError` close ``client`` (so the next try reconnects), back off and
    retry, at most ``policy.attempts`` calls in all. Non-transient errors (auth, host key, command) raise at once."""
    if policy.attempts < 1:
        raise ParameterError("retry attempts must be >= 1")
    for attempt in range(policy.attempts):
        try:
            return fn()
        except TRANSIENT_ERRORS as exc:
            if client is not None:
                client.close()
            if attempt == policy.attempts - 1 or should_stop():
                raise
            delay = policy.delay_s(attempt, rng)
            if on_retry is not None:
                on_retry(attempt + 1, exc, delay)
            sleep(delay)
            if should_stop():
                raise
    raise AssertionError("unreachable")  # pragma: no cover


# --- background worker --------------------------------------------------------------------------------------------

class RouterWorker:
    """Runs router operations one at a time on a background thread, each with :func:`with_retries`.

    ``submit(name, fn)`` returns a :class:`concurrent.futures.Future`; ``fn`` receives the :class:`RouterClient`.
    ``on_state(state, message)`` reports ``"ok"``, ``"reconnecting"`` or ``"error"``; ``on_busy(True/False)`` is
    called when an operation starts and ends. The queue is bounded: when it is full, ``submit`` fails the future
    with :class:`RouterError` instead of blocking the caller.
    """

    def __init__(self, client: RouterClient, policy: RetryPolicy = RetryPolicy(),
                 on_state: Callable[[str, str], None] | None = None, max_queue: int = 16,
                 on_busy: Callable[[bool], None] | None = None) -> None:

        self.client, self.policy = client, policy
        self.on_state = on_state or (lambda state, message: None)
        self.on_busy = on_busy or (lambda busy: None)
        self._queue: "queue.Queue[tuple[str, Callable, Future] | None]" = queue.Queue(maxsize=max_queue)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="router-worker", daemon=True)
        self._thread.start()

    def submit(self, name: str, fn: Callable[[RouterClient], T]):
        fut: Future = Future()
        if self._stop.is_set():
            fut.set_exception(RouterError("router worker is stopped"))
            return fut
        try:
            self._queue.put_nowait((name, fn, fut))
        except queue.Full:
            fut.set_exception(RouterError(f"router is busy ({self._queue.maxsize} operations queued); {name} refused"))
        return fut

    def _loop(self) -> None:
        while not self._stop.is_set():
            item = self._queue.get()
            if item is None:
                break
            name, fn, fut = item
            if not fut.set_running_or_notify_cancel():
                continue

            def retry_note(n: int, exc: RouterError, delay: float, name: str = name) -> None:
                self.on_state("reconnecting", f"{name}: {exc}; retry {n} in {delay:.1f} s")
            self.on_busy(True)
            try:
                result = with_retries(lambda: fn(self.client), self.policy, client=self.client,
                                      sleep=self._stop.wait, on_retry=retry_note, should_stop=self._stop.is_set)
            except BaseException as exc:  # noqa: BLE001 - reported through the future, the worker keeps running
                self.on_state("error", f"{name}: {exc}")
                fut.set_exception(exc)
            else:
                self.on_state("ok", f"{name} done")
                fut.set_result(result)
            finally:
                self.on_busy(False)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop after the running operation (its retries are cut short); pending ones fail."""

        self._stop.set()
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                item[2].set_exception(RouterError("router worker stopped"))
        try:
            self._queue.put_nowait(None)
        except queue.Full:
            pass
        self._thread.join(timeout_s)
        self.client.close()



__all__ = ["RetryPolicy", "RouterWorker", "with_retries"]
