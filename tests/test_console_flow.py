"""The console's flow control toward a slow page (services/console/service.py Page): one
status and one image in flight, the newest waiting, the rest skipped and counted; and the
seat's reasons for a refused confirmation (seat.py)."""

from __future__ import annotations

import pytest

from activeteleop.services.console.seat import PilotSeat
from activeteleop.services.console.service import (
    ACK_TIMEOUT_S,
    ConsoleSettings,
    Page,
    console_token,
    token_verdict,
)
from activeteleop.services.runtime import zenoh_config


def test_a_slow_page_gets_the_newest_status_and_image_never_a_queue():
    t = [0.0]
    page = Page("p1", ws=None, clock=lambda: t[0])
    page.offer("status", "s1")
    page.offer("image", b"i1")
    assert page.due(t[0]) == {"status": "s1", "image": b"i1"}
    for n in range(2, 12):            # the page draws nothing for a while
        page.offer("status", f"s{n}")
        t[0] += 0.1
        assert page.due(t[0]) == {}
    assert page.skipped["status"] == 9 and page.pending["status"] == "s11"
    page.ack("status")                # drawn: the newest goes, the image still waits
    assert page.due(t[0]) == {"status": "s11"}
    page.offer("image", b"i2")
    assert page.due(t[0]) == {}
    t[0] += ACK_TIMEOUT_S + 0.01      # an acknowledgement lost: it goes anyway
    assert page.due(t[0]) == {"image": b"i2"}
    assert page.sent == {"status": 2, "image": 2}


def test_an_unknown_flow_is_a_malformed_message():
    with pytest.raises(ValueError, match="video"):
        Page("p1", ws=None).ack("video")


def test_a_refused_confirmation_says_why():
    seat = PilotSeat(confirm_timeout_s=10.0)
    seat.connect("pilot")
    seat.connect("viewer")
    token = seat.ask("pilot", "arm", 0.0)
    assert seat.confirm_verdict("viewer", token, 1.0) == (
        None, "only the pilot who asked confirms")
    late = seat.ask("pilot", "takeoff", 0.0)
    action, why = seat.confirm_verdict("pilot", late, 13.4)
    assert action is None and why == ("the confirmation of takeoff came 3.4 s after its 10 s "
                                      "ran out: ask again")
    ok = seat.ask("pilot", "land", 0.0)
    assert seat.confirm_verdict("pilot", ok, 9.9) == ("land", "")
    assert seat.confirm_verdict("pilot", ok, 9.9)[0] is None          # once only
    assert "already used" in seat.confirm_verdict("pilot", ok, 9.9)[1]


def test_the_console_needs_its_token_in_the_query_or_the_cookie():
    token = "s3cret-token-of-this-run"
    assert token_verdict(token, token, None) is None
    assert token_verdict(token, None, token) is None
    assert token_verdict(token, None, None).startswith("no token")
    assert token_verdict(token, "guess", None) == "wrong token"
    assert token_verdict(token, None, "s3cret-token-of-this-ru") == "wrong token"


def test_a_restarted_console_keeps_the_token_of_its_run(tmp_path, monkeypatch):
    monkeypatch.setenv(zenoh_config.ENV_STATE_DIR, str(tmp_path))
    first = console_token(ConsoleSettings())
    assert len(first) >= 20 and console_token(ConsoleSettings()) == first
    assert (tmp_path / "operator-console.token").stat().st_mode & 0o777 == 0o600
    assert console_token(ConsoleSettings(token="given-by-the-settings")) == "given-by-the-settings"
    monkeypatch.delenv(zenoh_config.ENV_STATE_DIR)
    assert console_token(ConsoleSettings()) != first          # no run folder: one per start
