"""Rerun bridge: everything on the bus into a Rerun recording and/or a live web viewer.

- :mod:`kobo.services.bridge.mapping` -- message -> (entity path, archetype) mapping, decimation
  (pure: no zenoh; the entity-path table is in its docstring);
- :mod:`kobo.services.bridge.recording` -- the recording stream, and :func:`entity_paths` to read
  a recording back;
- :mod:`kobo.services.bridge.viewer` -- the ``rerun`` CLI spawned as a web viewer on 127.0.0.1;
- :mod:`kobo.services.bridge.service` / :mod:`kobo.services.bridge.cli` -- wiring,
  ``kobo bridge`` and ``kobo view``.

Importing this package does not import rerun.
"""

from kobo.services.bridge.recording import RecordingError, entity_paths

__all__ = ["RecordingError", "entity_paths"]
