"""A progress bar (tqdm) that appears only once there is work, for the command-line tools."""

from __future__ import annotations

from typing import Any

SMOOTHING = 0.05  # tqdm's rate: an exponential average over the updates, close to the mean over the run


class LazyBar:
    """Call with (done, total); the bar is created on the first call, so a run with nothing to do prints
    nothing. ``quiet`` turns it off."""

    def __init__(self, unit: str, quiet: bool = False):
        self.unit, self.quiet = unit, quiet
        self.bar: Any = None
        self.closed = False

    def __call__(self, done: int, total: int) -> None:
        if self.quiet or self.closed:
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit=self.unit, dynamic_ncols=True, smoothing=SMOOTHING)
        if done >= total:  # the last step: close() draws the final bar, once (an update would draw it too)
            self.bar.n = done
            self.close()
            return
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None and not self.closed:
            self.bar.close()
        self.closed = True
