"""Which pages may open the console's WebSocket (cross-site WebSocket hijacking): the rule as a
pure function; the refusal of a real console is in test_console_browser.py."""

from __future__ import annotations

import pytest

from activeteleop.services.console.service import allowed_origin


@pytest.mark.parametrize("origin", [
    None,                                   # not a browser: a script, a test, curl
    "http://127.0.0.1:8090",
    "http://localhost:8090",
    "http://ground.lab:8090",               # the console's own host name
])
def test_the_consoles_own_page_and_non_browsers_may_connect(origin):
    assert allowed_origin(origin, "ground.lab", 8090, ())


@pytest.mark.parametrize("origin", [
    "http://evil.example",
    "http://127.0.0.1:8091",                # another local page, another port
    "https://127.0.0.1:8090",               # another scheme is another origin
    "http://127.0.0.1:8090.evil.example",
    "null",                                 # a sandboxed frame or a file:// page
    "",
])
def test_any_other_page_is_refused(origin):
    assert not allowed_origin(origin, "127.0.0.1", 8090, ())


def test_an_origin_listed_in_the_settings_is_allowed():
    extra = ("https://console.lab.example",)
    assert allowed_origin("https://console.lab.example", "127.0.0.1", 8090, extra)
    assert not allowed_origin("https://other.lab.example", "127.0.0.1", 8090, extra)
