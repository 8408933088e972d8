"""Skill library of thesis ch. 2: an incremental, open-ended mixture of Interaction ProMPs.

Modules (all pure except ``service.py``):

- ``config``: :class:`~kobo.services.skills.config.LibraryConfig` (hyperparameters of Algorithm 1,
  with the mapping of T_nov / T_merge to chi-square tests) and the service config.
- ``normalize``: personal workspace from a calibration recording, eq. (2.15).
- ``mixture``: Algorithm 1 (eq. 2.5-2.12) on stacked weights.
- ``decision``: run-time gating with phase-speed estimation and "unknown" (eq. 2.13), the
  conditioned robot response (eq. 2.14).
- ``library``: the pipeline demonstration -> weights -> mixture, persistence (msgpack).
- ``demos``: demonstration CSVs and bus messages; ``segment``: motions from a wrist stream.
- ``baselines``: labeled ML, batch EM, Monte-Carlo KL; ``evaluation``: Table 2.1 form.
- ``service`` / ``cli``: ``kobo skills serve|learn|show|eval``.
"""
