"""Operator requests: abort beats stop beats pause; resume only clears a pause."""

from __future__ import annotations

from service.engine.control import RunControl


def test_a_weaker_request_never_replaces_a_stronger_one() -> None:
    c = RunControl()
    c.stop()
    c.pause()
    assert c.requested == "stop"
    c.abort("smoke")
    c.stop()
    c.pause()
    assert c.requested == "abort" and c.reason == "smoke"


def test_resume_clears_only_a_pause() -> None:
    c = RunControl()
    c.pause()
    c.resume()
    assert c.requested is None
    c.stop()
    c.resume()
    assert c.requested == "stop"
