"""The progress bar: drawn only on terminals; the bar text the training log shares."""

import io as stdio

from ps_jax.progress import Progress, bar_text


def test_progress_bar_only_on_terminals():
    class Tty(stdio.StringIO):
        def isatty(self):
            return True

    s = Tty()
    bar = Progress(3, "infer", stream=s)
    for _ in range(3):
        bar.update("x")
    bar.clear()
    text = s.getvalue()
    assert "[" + "#" * 28 + "] 3/3" in text and text.endswith("\r\033[K")
    plain = stdio.StringIO()
    bar = Progress(3, stream=plain)
    bar.update()
    bar.clear()
    assert plain.getvalue() == ""
    assert not Progress(1, stream=Tty()).enabled


def test_bar_text():
    assert bar_text(0.0, 4) == "[....]"
    assert bar_text(0.5, 4, empty=" ") == "[##  ]"
    assert bar_text(1.0, 4) == "[####]" and bar_text(2.0, 4) == "[####]"
