"""The replay's clock under control (tools/recording/playback.py): rate, pause, seek and end
never jump the position; a seek is taken once."""

from __future__ import annotations

import pytest

from activeteleop.tools.recording.playback import ENDED, PAUSED, PLAYING, PlaybackClock

S = 1_000_000_000
T0 = 5 * S


def test_playing_advances_at_the_rate_from_the_first_message():
    clock = PlaybackClock(T0, T0 + 10 * S, rate=2.0)
    assert clock.wait_s(T0, now=100.0) == 0.0               # the first message is due at once
    assert clock.wait_s(T0 + 4 * S, now=100.0) == pytest.approx(2.0)
    assert clock.position(101.0) == T0 + 2 * S
    assert clock.position(200.0) == T0 + 10 * S             # never past the end


def test_pause_holds_the_position_and_play_resumes_from_it():
    clock = PlaybackClock(T0, T0 + 10 * S)
    clock.start(0.0, T0)
    clock.pause(3.0)
    assert clock.status == PAUSED and clock.position(50.0) == T0 + 3 * S
    assert clock.wait_s(T0 + 4 * S, now=50.0) is None
    clock.play(60.0)
    assert clock.position(61.0) == T0 + 4 * S
    assert clock.wait_s(T0 + 4 * S, now=61.0) == 0.0


def test_a_rate_change_keeps_the_position():
    clock = PlaybackClock(T0, T0 + 10 * S)
    clock.start(0.0, T0)
    clock.set_rate(4.0, 2.0)
    assert clock.position(2.0) == T0 + 2 * S
    assert clock.position(3.0) == T0 + 6 * S
    with pytest.raises(ValueError):
        clock.set_rate(0.0, 3.0)


def test_a_seek_is_clamped_taken_once_and_keeps_a_pause():
    clock = PlaybackClock(T0, T0 + 10 * S)
    clock.start(0.0, T0)
    clock.pause(1.0)
    assert clock.seek(T0 + 99 * S, 2.0) == T0 + 10 * S
    assert clock.seek(0, 2.0) == T0
    assert clock.take_seek() == T0 and clock.take_seek() is None
    assert clock.status == PAUSED and clock.position(9.0) == T0


def test_the_end_waits_for_a_seek_or_a_play_from_the_start():
    clock = PlaybackClock(T0, T0 + 10 * S)
    clock.end(20.0)
    assert clock.status == ENDED and clock.wait_s(T0, 21.0) is None
    clock.play(22.0)
    assert clock.status == PLAYING and clock.take_seek() == T0
    assert clock.position(23.0) == T0 + 1 * S


def test_restart_plays_the_next_pass_from_its_first_message():
    clock = PlaybackClock(T0, T0 + 10 * S)
    clock.start(0.0, T0)
    clock.restart()
    assert clock.wait_s(T0, now=500.0) == 0.0
    assert clock.wait_s(T0 + S, now=500.0) == pytest.approx(1.0)
