"""Subgoal rewards a person defines before learning (thesis eq. 4.3-4.4), by state variables.

A subgoal is part of the state vector: a mapping from state variables to values, in the
words of the task's :attr:`~kobo.services.learner.tasks.TabularTask.describe` (what the
console shows), e.g. ``{"bowl": "SUGAR"}`` in the kitchen or ``{"holding": "yes"}`` in
sorting. ``r_sg^i(s) = 1`` where every variable of subgoal ``i`` has its value (eq. 4.3);
``r_sg = sum_i r_sg^i`` (eq. 4.4), paid on entering (see :mod:`..choices`), scaled by eta
(eq. 4.6). As text (flags, configs): ``"bowl=SUGAR"``, several variables ``"arm=AT-BOWL,
bowl=SUGAR"``.

Shapes: ``masks: (I, S)``, one row per subgoal.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from kobo.services.learner.tasks import TabularTask

__all__ = ["parse_subgoal", "subgoal_masks"]

BoolArray = npt.NDArray[np.bool_]


def parse_subgoal(text: str) -> dict[str, str]:
    """``"arm=AT-BOWL,bowl=SUGAR"`` -> ``{"arm": "AT-BOWL", "bowl": "SUGAR"}``."""
    out: dict[str, str] = {}
    for part in text.split(","):
        name, sep, value = part.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise ValueError(f"subgoal {text!r}: expected VARIABLE=VALUE[,VARIABLE=VALUE]")
        out[name.strip()] = value.strip()
    return out


def subgoal_masks(task: TabularTask, subgoals: Sequence[Mapping[str, str]]) -> BoolArray:
    """``(I, S)``: the states where each subgoal holds; ValueError naming a bad one."""
    described = [task.describe(s) for s in range(task.state_count)]
    masks = np.zeros((len(subgoals), task.state_count), dtype=bool)
    for i, subgoal in enumerate(subgoals):
        if not subgoal:
            raise ValueError(f"subgoal {i + 1} of {task.name} names no state variable")
        for name, value in subgoal.items():
            values = sorted({d[name] for d in described if name in d})
            if not values:
                known = ", ".join(sorted(described[0]))
                raise ValueError(f"{task.name} has no state variable {name!r} (has: {known})")
            if value not in values:
                raise ValueError(
                    f"{task.name} variable {name!r} is never {value!r} (values: "
                    f"{', '.join(values)})"
                )
        masks[i] = [all(d.get(k) == v for k, v in subgoal.items()) for d in described]
    return masks
