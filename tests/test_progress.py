"""cha_tf.progress: the progress line's rate follows the machine's current speed, and the
time left counts the evaluations still due."""

import pytest

from cha_tf.progress import Throughput, format_duration


class FakeClock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


def _steps(throughput, clock, first, last, seconds_each):
    for done in range(first, last + 1):
        clock.now += seconds_each
        throughput.tick(done)


def test_rate_recovers_after_a_slow_period_and_the_mean_does_not():
    clock = FakeClock()
    t = Throughput(start=0, batch_size=16, window=60.0, clock=clock)
    _steps(t, clock, 1, 2, 30.0)  # tracing steps: not timed
    assert t.rate() is None and t.seconds_left(2, 100, 0) is None
    _steps(t, clock, 3, 40, 10.0)  # a shared machine: 1.6 samples/s
    assert t.rate() == pytest.approx(1.6)
    _steps(t, clock, 41, 80, 2.0)  # the cores back: 8 samples/s
    assert t.rate() == pytest.approx(8.0)
    assert t.mean_rate() == pytest.approx(78 * 16 / (38 * 10.0 + 40 * 2.0))
    assert t.seconds_left(80, 100, 0) == pytest.approx(20 * 2.0)


def test_evaluations_are_left_out_of_the_rate_and_added_to_the_time_left():
    clock = FakeClock()
    t = Throughput(start=100, batch_size=8, window=1e9, clock=clock)
    _steps(t, clock, 101, 110, 1.0)
    with t.evaluation():
        clock.now += 500.0
    _steps(t, clock, 111, 120, 1.0)
    assert t.rate() == pytest.approx(8.0)  # 18 steps in 18 s of steps
    # From step 120 to 200 with eval_every=50: evaluations at 150 and 200 (the end).
    assert t.seconds_left(120, 200, 50) == pytest.approx(80 * 1.0 + 2 * 500.0)
    # 210 iterations: 150, 200, and the end's evaluation at 210.
    assert t.seconds_left(120, 210, 50) == pytest.approx(90 * 1.0 + 3 * 500.0)


def test_format_duration():
    assert format_duration(None) == "?"
    assert format_duration(3 * 3600 + 5 * 60 + 7.9) == "3:05:07"
