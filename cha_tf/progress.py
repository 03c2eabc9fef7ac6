"""The training loop's progress figures: recent samples per second and the time left.

The rate is that of the training steps (checkpoint writes included) over the last
``window`` seconds of step time, so it follows the machine's current speed: a run
that shared its cores for an hour shows its speed once it has them again, not an
average since it started. Evaluations are timed apart: they are left out of the
rate and added to the time left, one per evaluation still due.
"""

import collections
import time
from contextlib import contextmanager

__all__ = ["Throughput", "format_duration"]


class Throughput:
    """Samples per second of a start's steps, timed from its third (the first two
    trace the step function), and its estimated time left.

    Args:
      start: the step the start resumed from.
      batch_size: samples per step.
      window: seconds of step time the rate is measured over.
      clock: a ``time.time``-like function (tests pass their own).
    """

    def __init__(self, start, batch_size, window=300.0, clock=time.time):
        self.start, self.batch_size, self.window, self.clock = start, batch_size, window, clock
        self._marks = collections.deque()  # (step done, step seconds so far)
        self._step_seconds = 0.0
        self._last = None
        self._first = None  # the first timed step
        self._evaluations = []  # seconds each timed evaluation took

    def tick(self, done):
        """Step ``done`` has finished."""
        now = self.clock()
        if self._last is None:
            if done - self.start >= 2:
                self._last, self._first = now, done
                self._marks.append((done, 0.0))
            return
        self._step_seconds += now - self._last
        self._last = now
        self._marks.append((done, self._step_seconds))
        while len(self._marks) > 2 and self._step_seconds - self._marks[1][1] >= self.window:
            self._marks.popleft()

    @contextmanager
    def evaluation(self):
        """Time an evaluation apart from the steps around it."""
        began = self.clock()
        try:
            yield
        finally:
            took = self.clock() - began
            self._evaluations.append(took)
            if self._last is not None:
                self._last += took

    def rate(self):
        """Samples per second over the recent window; ``None`` before two timed steps."""
        if len(self._marks) < 2:
            return None
        (first, at_first), (last, at_last) = self._marks[0], self._marks[-1]
        if at_last <= at_first:
            return None
        return (last - first) * self.batch_size / (at_last - at_first)

    def mean_rate(self):
        """Samples per second over every timed step of this start."""
        if self._step_seconds <= 0:
            return None
        return (self._marks[-1][0] - self._first) * self.batch_size / self._step_seconds

    def seconds_left(self, done, iterations, eval_every):
        """Steps left at the recent rate, plus the evaluations still due (every
        ``eval_every`` steps and one at the end) at their mean time so far."""
        rate = self.rate()
        if rate is None:
            return None
        left = (iterations - done) * self.batch_size / rate
        if eval_every and self._evaluations:
            due = iterations // eval_every - done // eval_every
            due += iterations % eval_every != 0
            left += due * sum(self._evaluations) / len(self._evaluations)
        return left


def format_duration(seconds):
    """``H:MM:SS``, or ``?`` for ``None``."""
    if seconds is None:
        return "?"
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"
