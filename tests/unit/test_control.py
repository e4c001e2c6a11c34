"""The operator channel the runner reads: it carries the request in force; an abort stays."""

from __future__ import annotations

from service.engine.control import RunControl


def test_an_abort_is_never_taken_back() -> None:
    c = RunControl()
    c.abort("smoke")
    c.stop()
    c.pause()
    c.resume()
    c.request(None)
    assert c.requested == "abort" and c.reason == "smoke"


def test_resume_clears_only_a_pause() -> None:
    c = RunControl()
    c.pause()
    c.resume()
    assert c.requested is None
    c.stop()
    c.resume()
    assert c.requested == "stop"


def test_the_channel_carries_what_it_is_given() -> None:
    """Precedence is the lifecycle's rule (service.runs.actions), applied where requests are
    recorded: the channel carries the result, a stop after a pause included."""
    c = RunControl()
    c.pause("coffee")
    c.request("stop", "enough")
    assert (c.requested, c.reason) == ("stop", "enough")
