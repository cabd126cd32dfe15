"""Progress of a job that shows in a log file as well as on a terminal: a log line when each
phase starts and ends (with its seconds), and periodic iLQR iteration lines when stderr is not
a terminal (on a terminal the solver's tqdm bar shows instead)."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from torch import Tensor

log = logging.getLogger("torch_ilqr.experiments")


class Phases:
    """``with phases("open_loop"): ...`` logs the start and the end of a phase with its time;
    ``seconds`` maps each phase to its wall seconds, in order."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        log.info("phase %s: started", name)
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = time.perf_counter() - start
            log.info("phase %s: done in %.1f s", name, self.seconds[name])


class IterationLines:
    """A solver logger writing one line per ``every_s`` seconds of iterations (and the first
    and last), for logs that are not a terminal.  Implements ``torch_ilqr.logger.Logger``."""

    def __init__(self, name: str = "iLQR", every_s: float = 10.0):
        self.name = name
        self.every_s = float(every_s)
        self._last = -float("inf")

    def on_iteration(self, iteration: int, cost: Tensor, info: Mapping[str, Any]) -> None:
        now = time.monotonic()
        if iteration == 0 or now - self._last >= self.every_s:
            self._last = now
            c = cost.detach().double().cpu()
            log.info("%s: iteration %d, best cost %.6g, %s of %d members active", self.name,
                     iteration, float(c.min()), info.get("active", "?"), c.numel())

    def on_finish(self, result) -> None:
        log.info("%s: finished after %d iterations, best cost %.6g", self.name,
                 int(result.iterations.max()), float(result.cost.min()))
        self._last = -float("inf")


class FanOut:
    """Several solver loggers as one (None entries dropped)."""

    def __init__(self, *loggers):
        self.loggers = [lg for lg in loggers if lg is not None]

    def on_iteration(self, iteration: int, cost: Tensor, info: Mapping[str, Any]) -> None:
        for lg in self.loggers:
            lg.on_iteration(iteration, cost, info)

    def on_finish(self, result) -> None:
        for lg in self.loggers:
            lg.on_finish(result)
