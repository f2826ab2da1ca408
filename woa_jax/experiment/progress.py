"""Live progress of a run: a rich display on a terminal, plain log lines elsewhere.

Shows the phase (search iteration i/T, final trainings, validation), each whale's training
progress, the best fitness so far, the run's overall progress and the ETA.

Messages and log lines go to the ``woa_jax.experiment`` logger at INFO; with that logger
above INFO (``--quiet``, or ``logging.getLogger("woa_jax.experiment").setLevel("WARNING")``
in a notebook) nothing is shown, not even the live display.
"""

from __future__ import annotations

import logging
import sys
import time
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

log = logging.getLogger("woa_jax.experiment")


class StdStream(logging.StreamHandler):
    """A handler writing to sys.stderr or sys.stdout as it is at each message (so the live
    display, which redirects it, prints the message above itself)."""

    def __init__(self, name: str = "stderr"):
        super().__init__()
        self._name = name

    @property
    def stream(self) -> Any:  # noqa: D102
        return getattr(sys, self._name)

    @stream.setter
    def stream(self, value: Any) -> None:
        pass


def default_logging() -> None:
    """Show the experiment's INFO messages on stderr unless logging is configured already."""
    if not log.hasHandlers():
        log.addHandler(StdStream())
        if log.level == logging.NOTSET:
            log.setLevel(logging.INFO)


class RunProgress:
    """Progress of the whole run in units of trainings (a whale's share of its budget).

    Args:
      total: the run's number of trainings (search and final), the ETA's denominator.
      enabled: use the live display on a terminal (otherwise: plain log lines).
      quiet: show nothing at all (as does the ``woa_jax.experiment`` logger above INFO).
      console: a rich Console (default: stderr).
      log_every_s: seconds between plain log lines when not on a terminal.
    """

    def __init__(self, total: int, enabled: bool = True, console: Console | None = None,
                 log_every_s: float = 15.0, quiet: bool = False):
        default_logging()
        self.console = console or Console(stderr=True)
        self.quiet = quiet
        self.live = enabled and self.console.is_terminal
        self.total = max(int(total), 1)
        self.done = 0.0  # finished trainings
        self.current = 0.0  # share of the trainings in flight
        self.phase_name = ""
        self.whales = ""
        self.best = float("nan")
        self.log_every_s = log_every_s
        self._last_log = 0.0
        self._t0 = time.monotonic()
        self._progress: Progress | None = None
        self._task = None

    @property
    def enabled(self) -> bool:
        """Whether anything is shown (not quiet, and the logger shows INFO)."""
        return not self.quiet and log.isEnabledFor(logging.INFO)

    def __enter__(self) -> RunProgress:
        if self.live and self.enabled:
            self._progress = Progress(
                TextColumn("[bold]{task.fields[phase]}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("trainings  best fitness {task.fields[best]}"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                TextColumn("\n  whales: {task.fields[whales]}"),
                console=self.console,
                refresh_per_second=4,
            )
            self._progress.__enter__()
            self._task = self._progress.add_task("run", total=self.total, phase="", best="-",
                                                 whales="")
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)
            self._progress = None

    def phase(self, name: str) -> None:
        """Start a phase (its name is shown)."""
        self.phase_name = name
        self.whales = ""
        self._draw(force=True)

    def add_done(self, n: float) -> None:
        """Count n trainings as finished (also those reused on resume)."""
        self.done += n
        self.current = 0.0
        self._draw(force=True)

    def update(self, whale_fraction: Any) -> None:
        """Each in-flight whale's fraction of its training budget."""
        fr = np.asarray(whale_fraction, float).ravel()
        self.current = float(fr.sum())
        self.whales = " ".join(f"{100 * f:3.0f}%" for f in fr)
        self._draw()

    def set_best(self, best: float) -> None:
        """The best fitness found so far."""
        self.best = float(best)
        self._draw(force=True)

    def message(self, text: str) -> None:
        """A line above the display (or to the log)."""
        if not self.quiet:
            log.info(text)

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        best = f"{self.best:.4g}" if np.isfinite(self.best) else "-"
        if self._progress is not None:
            self._progress.update(self._task, completed=min(self.done + self.current, self.total),
                                  phase=self.phase_name, best=best, whales=self.whales)
            return
        now = time.monotonic()
        if not force and now - self._last_log < self.log_every_s:
            return
        self._last_log = now
        el = now - self._t0
        frac = min((self.done + self.current) / self.total, 1.0)
        eta = el / frac * (1 - frac) if frac > 0.01 and self.done + self.current > 0 else None
        eta_s = f"{eta:.0f}s" if eta is not None else "?"
        log.info(f"[{el:6.0f}s] {self.phase_name} | {self.done + self.current:.2f}/{self.total} "
                 f"trainings | best {best} | ETA ~{eta_s} (this session) | whales {self.whales}")
