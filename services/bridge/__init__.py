"""Rerun bridge: everything on the bus into a Rerun recording and/or a live web viewer.

- :mod:`services.bridge.mapping` -- message -> (entity path, archetype) mapping, decimation
  (pure: no zenoh; the entity-path table is in its docstring);
- :mod:`services.bridge.recording` -- the recording stream, and :func:`entity_paths` to read
  a recording back;
- :mod:`services.bridge.viewer` -- the ``rerun`` CLI spawned as a web viewer on 127.0.0.1;
- :mod:`services.bridge.service` / :mod:`services.bridge.cli` -- wiring, ``kobo bridge`` and
  ``kobo view``.

Importing this package does not import rerun.
"""

from services.bridge.recording import RecordingError, entity_paths

__all__ = ["RecordingError", "entity_paths"]
