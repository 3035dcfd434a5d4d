"""Progress: a bar on a terminal, nothing in CI / pipes / with --quiet, the line cleared at the end."""

import io

from packmj.progress import Progress


class Tty(io.StringIO):
    def isatty(self):
        return True


def test_bar_on_a_terminal_is_drawn_and_cleared():
    s = Tty()
    with Progress(3, "replay", stream=s) as p:
        for k in range(3):
            p(f"trial {k}")
    out = s.getvalue()
    assert "\r" in out and "replay [" in out and "3/3" in out and "trial 2" in out
    assert out.endswith("\r") and out.split("\r")[-2].strip() == ""  # the last write clears the line


def test_silent_off_a_terminal_and_when_quiet():
    for stream, quiet in ((io.StringIO(), False), (Tty(), True)):
        with Progress(2, "discover", stream=stream, quiet=quiet) as p:
            p("a")
            p("b")
        assert stream.getvalue() == "" and p.done == 2
