"""Human motion data: wrist streams, scenario generators and the mocap injector.

Pure modules (no zenoh): :mod:`.streams` (CSV formats), :mod:`.scenarios` (salad task of
thesis section 2.3.2, pick-and-place of fig. 3.5, shared motion/noise building blocks),
:mod:`.injector` (pacing), :mod:`.sources` (file or scenario samples). Wiring:
:mod:`.service` (the injector service), :mod:`.cli` (``kobo inject``, ``kobo generate``).
"""
