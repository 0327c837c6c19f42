"""The command-line progress bar: nothing before there is work, and the finished bar drawn once."""

from __future__ import annotations

import time

import pytest

from mcloc.progress import LazyBar


def test_the_finished_bar_is_drawn_once(capsys: pytest.CaptureFixture[str]) -> None:
    bar = LazyBar("episode")
    for done in range(5):
        bar(done, 5)
    time.sleep(0.15)          # past tqdm's mininterval: an update to 5/5 would draw, and close() again
    bar(5, 5)
    bar.close()
    err = capsys.readouterr().err
    assert err.count("5/5") == 1, err


def test_a_bar_with_nothing_to_do_prints_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    LazyBar("frame").close()
    LazyBar("frame", quiet=True)(1, 5)
    assert capsys.readouterr().err == ""
