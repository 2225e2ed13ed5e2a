"""Transport delay of the valve input as a preallocated ring of time-stamped input changes.

The host and the emulator call Plant.advance with arbitrary durations (0.3 ms then 0.7 ms, or
whatever the real-time clock gives), so the delayed input is kept as the instants at which it
changes rather than as one sample per integration step: the plant splits its RK4 steps at those
instants, the held input never switches inside a step, and the response is shifted by exactly
the delay for any call pattern. The ring never grows; it is sized far beyond the number of
distinct inputs a caller can issue within one delay.
"""

from __future__ import annotations


class DelayLine:
    """u(t − delay) for a piecewise-constant u(t) given by push(t, u) in time order."""

    __slots__ = ("_count", "_head", "_last", "_times", "_values", "capacity", "delay", "value")

    def __init__(self, delay: float, capacity: int = 256) -> None:
        self.delay = delay
        self.capacity = capacity
        self._times = [0.0] * capacity
        self._values = [0.0] * capacity
        self.reset()

    def reset(self, u0: float = 0.0) -> None:
        """Forget pending changes; the input has been u0 for ever."""
        self._head = 0
        self._count = 0
        self._last = u0
        self.value = u0

    def push(self, t: float, u: float) -> None:
        """The input becomes u at time t (not before the previous push); it emerges at t + delay.

        When the ring is full (more than `capacity` changes within one delay) the newest pending
        change takes the new value: an input held for less than delay/capacity is dropped.
        """
        if u == self._last:
            return
        self._last = u
        if self._count == self.capacity:
            self._values[(self._head + self._count - 1) % self.capacity] = u
            return
        i = (self._head + self._count) % self.capacity
        self._times[i] = t + self.delay
        self._values[i] = u
        self._count += 1

    def at(self, t: float, eps: float) -> float:
        """Delayed input at time t (changes due by t + eps are applied); t must not decrease."""
        while self._count and self._times[self._head] <= t + eps:
            self.value = self._values[self._head]
            self._head = (self._head + 1) % self.capacity
            self._count -= 1
        return self.value

    def next_change(self) -> float:
        """Time at which the delayed input next changes (inf if no change is pending)."""
        return self._times[self._head] if self._count else float("inf")
