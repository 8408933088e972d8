"""The two sequential tasks of thesis section 4.3 as tabular MDPs.

- :mod:`.kitchen` -- the cocktail kitchen (648 states, 7 actions, reward +-100).
- :mod:`.sorting` -- weight sorting (12 states, 6 actions, reward +-10).

Both are :class:`~.base.TabularTask` tables, so a step is an index lookup and many learners
run in lockstep (see :mod:`kobo.services.learner.evaluation`).
"""

from __future__ import annotations

from kobo.services.learner.tasks.base import FAILURE, NONE, ONGOING, SUCCESS, TabularTask
from kobo.services.learner.tasks.kitchen import make_kitchen
from kobo.services.learner.tasks.sorting import make_sorting

__all__ = [
    "FAILURE",
    "NONE",
    "ONGOING",
    "SUCCESS",
    "TabularTask",
    "make_kitchen",
    "make_sorting",
    "make_task",
]


def make_task(name: str) -> TabularTask:
    """``"kitchen"`` or ``"sorting"``; ValueError naming the bad value otherwise."""
    if name == "kitchen":
        return make_kitchen()
    if name == "sorting":
        return make_sorting()
    raise ValueError(f"unknown task {name!r} (expected 'kitchen' or 'sorting')")
