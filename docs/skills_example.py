# %% [markdown]
# # The skill library in ten lines (thesis ch. 2)
#
# Learn coupled human-robot demonstrations incrementally, recognise a half-seen motion and
# condition the robot's response on it (eq. 2.13-2.14), then plot. Run it as a script
# (`.venv/bin/python docs/skills_example.py [OUT.png]`) or cell by cell in a notebook;
# `tests/services/skills/test_docs_example.py` runs it.

# %%
import sys

import numpy as np

from kobo.common.formats import Demonstration
from kobo.services.skills.library import SkillLibrary


def reach(goal: np.ndarray, rng: np.random.Generator) -> Demonstration:
    """A 1.5 s reach to ``goal`` (metres); the robot's 7 joints follow the hand's end point."""
    t = np.linspace(0.0, 1.5, 90)
    s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])
    end = goal + rng.normal(0.0, 0.02, 3)
    human = np.outer(s, end) + rng.normal(0.0, 0.005, (t.size, 3))
    robot = np.outer(s, np.r_[end, end[:2] * 2.0, end[2] - end[0], end[1] + end[2]])  # coupling
    return Demonstration(times_s=t, human=human, robot=robot,
                         robot_columns=tuple(f"q{i}" for i in range(1, 8)))  # fmt: skip


rng = np.random.default_rng(0)
goals = {"left": np.array([0.3, 0.4, 0.1]), "right": np.array([0.3, -0.4, 0.1]),
         "up": np.array([0.1, 0.0, 0.5])}  # fmt: skip
demos = [reach(g, rng) for g in goals.values() for _ in range(8)]

# %% [markdown]
# `fit` derives the workspace of eq. (2.15) from the data. With `SkillLibrary()` you would
# call `set_workspace` first (from a calibration recording): `learn` refuses without one.

# %%
library = SkillLibrary.fit([demos[i] for i in rng.permutation(len(demos))])
print(f"{library.components} components from {library.demonstrations} demonstrations")

# %% [markdown]
# Observe the first half of a new "left" reach that ends further out, and ask for the
# robot's response.

# %%
new = reach(goals["left"] + np.array([0.04, 0.03, 0.0]), rng)  # a little further out
half = new.times_s.size // 2
decision = library.decide(new.times_s[:half], new.human[:half])
print(decision.state, decision.component_id, f"phase {decision.phase_end:.2f}")
assert decision.robot_trajectory is not None and decision.robot_prior is not None

# %%
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

z = decision.trajectory_phase
fig, ax = plt.subplots(figsize=(5, 3))
ax.plot(new.times_s / new.times_s[-1], new.robot[:, 0], "k", label="true robot q1")
ax.plot(z, decision.robot_prior[:, 0], "--", label="prior mean")
ax.plot(z, decision.robot_trajectory[:, 0], label="conditioned on half the reach")
ax.axvline(decision.phase_end, color="grey", lw=0.5)
ax.set_xlabel("phase")
ax.set_ylabel("q1 (rad)")
ax.legend(fontsize=7)
fig.tight_layout()
fig.savefig(sys.argv[1] if len(sys.argv) > 1 else "runs/skills_example.png")
