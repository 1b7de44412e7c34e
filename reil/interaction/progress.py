"""The one progress bar of a training run (rich): a description, the bar, `done/total UNIT`,
the rate in units per second, the time elapsed and the time left. `reil train` (over
environment steps, online; over updates, offline) and the CartPole engine's `reil train` use it.
Quiet when disabled, so callers do not branch."""
from __future__ import annotations


class ProgressBar:
    def __init__(self, total: int, unit: str, *, enabled: bool = True, completed: int = 0, description: str = ""):
        self.p = None
        if not enabled:
            return
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        self.p = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn(unit),
                          TextColumn("{task.fields[rate]}"),
                          TimeElapsedColumn(), TimeRemainingColumn(), transient=False)
        self.p.start()
        self.task = self.p.add_task(description, total=total, completed=completed, rate="")

    def update(self, completed: int, description: str | None = None) -> None:
        if self.p is None:
            return
        kw = {} if description is None else {"description": description}
        self.p.update(self.task, completed=completed, **kw)
        speed = self.p.tasks[self.task].speed  # rich's estimate over the last 30 s; None at first
        self.p.update(self.task, rate=f"{speed:,.0f}/s" if speed else "")

    def close(self) -> None:
        if self.p is not None:
            self.p.stop()
