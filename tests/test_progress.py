"""fixture_bench.progress: tqdm on a terminal, one plain line per interval otherwise; bad arguments refused."""

from __future__ import annotations

import io

import pytest

from fixture_bench.progress import IntervalLog, format_eta, format_rate, progress


class _Tty(io.StringIO):
    def isatty(self):
        return True


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.mark.parametrize("seconds,text", [(0, "0s"), (45, "45s"), (59.4, "59s"), (60, "1m"), (720, "12m"),
                                          (3600, "1h00m"), (3 * 3600 + 5 * 60, "3h05m"), (float("inf"), "?"),
                                          (-1, "?")],
                         ids=["zero", "seconds", "rounds-down", "one-minute", "minutes", "one-hour", "hours",
                              "unknown", "negative"])
def test_format_eta(seconds, text):
    assert format_eta(seconds) == text


@pytest.mark.parametrize("rate,text", [(38.4, "38 steps/s"), (1.0, "1 steps/s"), (0.125, "0.125 steps/s")],
                         ids=["many", "one", "below-one"])
def test_format_rate(rate, text):
    assert format_rate(rate, "steps") == text


def test_non_tty_prints_one_line_per_tenth_with_rate_and_eta():
    out, clock = io.StringIO(), _Clock()
    log = IntervalLog(40000, "train", "steps", stream=out, interval_s=1e9, clock=clock)
    for _ in range(40):  # 1000 steps per second
        clock.t += 1.0
        log.update(1000)
    log.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 10
    assert lines[2] == "[train] 12000/40000 steps (30%), 1000 steps/s, ETA 28s"
    assert lines[-1] == "[train] 40000/40000 steps (100%), 1000 steps/s, ETA 0s"


def test_non_tty_prints_after_interval_seconds_and_on_close():
    out, clock = io.StringIO(), _Clock()
    log = IntervalLog(1000, "evaluate", "episodes", stream=out, interval_s=30, clock=clock)
    clock.t = 10.0
    log.update(1)  # 0.1%, 10 s: nothing yet
    assert out.getvalue() == ""
    clock.t = 30.0
    log.update(1)
    assert out.getvalue() == "[evaluate] 2/1000 episodes (0%), 0.0667 episodes/s, ETA 4h09m\n"
    clock.t = 31.0
    log.update(1)
    log.close()
    log.close()  # a second close prints nothing more
    assert out.getvalue().splitlines()[-1].startswith("[evaluate] 3/1000 episodes (0%)")
    assert len(out.getvalue().splitlines()) == 2


def test_resumed_count_rates_only_the_new_work():
    out, clock = io.StringIO(), _Clock()
    log = IntervalLog(100, "train", "steps", stream=out, initial=50, interval_s=1e9, clock=clock)
    clock.t = 10.0
    log.update(10)
    assert out.getvalue() == "[train] 60/100 steps (60%), 1 steps/s, ETA 40s\n"


def test_progress_picks_interval_log_off_a_tty():
    out = io.StringIO()
    p = progress(10, "outer", "rounds", stream=out)
    assert isinstance(p, IntervalLog)
    p.update(10)
    p.close()
    assert out.getvalue().startswith("[outer] 10/10 rounds (100%)")


def test_progress_draws_tqdm_on_a_tty():
    out = _Tty()
    with progress(4, "removal", "episodes", stream=out) as p:
        assert not isinstance(p, IntervalLog)
        p.update(4)
    assert p.n == 4
    text = out.getvalue()
    assert "removal" in text and "4/4" in text and "episodes/s" in text


def test_default_stream_is_stderr(capsys):
    p = progress(2, "funnel", "episodes")
    p.update(2)
    p.close()
    got = capsys.readouterr()
    assert got.out == "" and got.err.startswith("[funnel] 2/2 episodes (100%)")


BAD = [
    (dict(total=0), "total must be an int >= 1, got 0"),
    (dict(total=2.5), "total must be an int >= 1, got 2.5"),
    (dict(total=True), "total must be an int >= 1, got True"),
    (dict(desc=""), "desc must be a non-empty string, got ''"),
    (dict(unit=None), "unit must be a non-empty string, got None"),
    (dict(interval_s=0), "interval_s must be a finite number > 0, got 0"),
    (dict(interval_s=float("nan")), "interval_s must be a finite number > 0, got nan"),
    (dict(interval_frac=1.5), "interval_frac must be in (0, 1], got 1.5"),
    (dict(initial=11), "initial must be an int in [0, total=10], got 11"),
    (dict(initial=-1), "initial must be an int in [0, total=10], got -1"),
]


@pytest.mark.parametrize("kwargs,message", BAD, ids=["total-zero", "total-float", "total-bool", "desc-empty",
                                                     "unit-none", "interval-zero", "interval-nan", "frac-above-one",
                                                     "initial-above-total", "initial-negative"])
def test_bad_arguments(kwargs, message):
    args = {**dict(total=10, desc="train", unit="steps", stream=io.StringIO()), **kwargs}
    with pytest.raises(ValueError) as e:
        progress(**args)
    assert message in str(e.value)
