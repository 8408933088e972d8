"""MINT-RL: multi-channel interactive Q-learning with self-confidence (thesis ch. 4).

Notation (thesis section 4.2): states ``s`` (``S`` of them), actions ``a`` (``A``), the
Q-function ``Q(s, a)`` (eq. 4.8, Alg. 3), the human-advice module ``A(s, a)`` (Alg. 4),
visits ``v(s)``, learning rate ``alpha(s) = 1/v(s)``, exploration ``epsilon(s) =
1/sqrt(v(s))`` (Alg. 5), self-confidence ``beta`` (Alg. 6, or per state), the proposed action
``a_pi`` and the human advice ``a_h`` (eq. 4.1: :data:`NO_INPUT`, :data:`REJECT` = -1, or
an action), feedback ``f_h`` in {+1, 0, -1} (eq. 4.2), subgoal reward ``r_sg`` scaled by
``eta`` (eq. 4.3-4.6).

:class:`~.core.MintBatch` holds ``N`` independent learners as arrays ``Q, A: (N, S, A)``,
``v: (N, S)`` so that many seeds run in lockstep; the live learner is ``N = 1``. This package
is pure: no zenoh, no bus.
"""

from __future__ import annotations

from kobo.services.learner.mintrl.core import (
    NO_INPUT,
    REJECT,
    Confidence,
    MintBatch,
    MintConfig,
    Why,
    random_true,
)

__all__ = ["NO_INPUT", "REJECT", "Confidence", "MintBatch", "MintConfig", "Why", "random_true"]
