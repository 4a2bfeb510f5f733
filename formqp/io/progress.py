"""One progress bar (tqdm, on stderr) for a single long plan.

Nothing shows for a plan that takes less than :data:`DELAY` seconds. After that the
bar names the stage (planning, then each output file being written), the time spent,
and for plans with regions, corridors or obstacles the convex steps so far and the
last step's solver status, read from the ``formqp.obstacles`` log. A plan solved by
one long QP sends nothing while it runs, so a ticker thread redraws the bar (its
clock) every :data:`TICK` seconds on a terminal, every :data:`QUIET_TICK` seconds
into a file or a pipe.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from types import TracebackType

from tqdm import tqdm

__all__ = ["DELAY", "QUIET_TICK", "TICK", "Progress"]

#: Seconds before the bar appears (short plans print nothing).
DELAY = 2.0
#: Seconds between redraws of the bar's clock on a terminal.
TICK = 0.5
#: Seconds between redraws when stderr is a file or a pipe (each redraw stays there).
QUIET_TICK = 15.0


class _StepCounter(logging.Handler):
    """Counts the convex step records of the obstacle modes into the bar."""

    def __init__(self, owner: Progress) -> None:
        super().__init__(logging.INFO)
        self.owner = owner

    def emit(self, record: logging.LogRecord) -> None:
        if isinstance(record.msg, str) and record.msg.startswith("convex step"):
            # args: step, solver, status, iterations, seconds, QP time so far
            step, solver, status = record.args[:3] if isinstance(record.args, tuple) else (
                "?", "?", "?")
            self.owner.steps = int(step) if isinstance(step, int) else self.owner.steps + 1
            self.owner.detail = f"{solver} {status}"


class Progress:
    """A context manager: the bar of one plan (nothing at all when ``show`` is false).

    Parameters
    ----------
    label : str
        Leads the bar, e.g. ``"formqp plan door_pipe"``.
    show : bool
        False: a silent stand-in (``stage`` does nothing).
    delay : float
        Seconds before the bar appears.
    """

    def __init__(self, label: str, show: bool = True, delay: float = DELAY) -> None:
        self.label = label
        self.show = show
        self.delay = delay
        self.steps = 0
        self.detail = ""
        self._stage = "planning"
        self._bar: tqdm | None = None
        self._done = threading.Event()
        self._ticker: threading.Thread | None = None
        self._handler = _StepCounter(self)
        self._log = logging.getLogger("formqp.obstacles")
        self._level = self._log.level
        self._began = 0.0
        self._open = False
        self._lock = threading.Lock()
        # A terminal redraws the bar in place; a log file gets a line now and then.
        self._live = sys.stderr.isatty()

    def stage(self, name: str) -> None:
        """Name the stage now running (``"writing trajectory.csv"``, say)."""
        self._stage = name
        if self._live:
            self._draw()

    def _text(self) -> str:
        if not self.steps:
            return f"{self.label}: {self._stage}"
        if self._stage == "planning":
            return f"{self.label}: planning, convex step {self.steps} ({self.detail})"
        return f"{self.label}: {self._stage} ({self.steps} convex steps)"

    def _draw(self) -> None:
        if not self._open or time.monotonic() - self._began < self.delay:
            return
        with self._lock:
            if self._bar is None:
                # Made at the first draw, after the delay: a short plan never has one.
                # A delay (however short) keeps tqdm from drawing before the clock
                # is set.
                self._bar = tqdm(total=None, file=sys.stderr, leave=False, delay=1e-9,
                                 bar_format="{desc} [{elapsed}]", dynamic_ncols=True)
                # The clock counts from the start of the plan, not from the bar's.
                self._bar.start_t -= time.monotonic() - self._began
            self._bar.set_description_str(self._text(), refresh=False)
            self._bar.refresh()

    def _tick(self) -> None:
        while not self._done.wait(TICK if self._live else QUIET_TICK):
            self._draw()

    def __enter__(self) -> Progress:
        if not self.show:
            return self
        self._began = time.monotonic()
        self._open = True
        self._log.addHandler(self._handler)
        if self._log.getEffectiveLevel() > logging.INFO:
            self._log.setLevel(logging.INFO)
        self._ticker = threading.Thread(target=self._tick, name="formqp-progress", daemon=True)
        self._ticker.start()
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if not self.show:
            return
        self._done.set()
        if self._ticker is not None:
            self._ticker.join()
        self._log.removeHandler(self._handler)
        self._log.setLevel(self._level)
        with self._lock:
            self._open = False
            if self._bar is not None:
                self._bar.close()
