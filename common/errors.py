"""The base of every error Kobo raises on purpose.

Library errors (zenoh's, msgspec's, an ``OSError``) are translated once, at the boundary
where they happen, into one of these with ``raise ... from exc``. Each also derives from the
builtin a caller would naturally catch (``ValueError`` for bad input, ``RuntimeError`` for a
failed operation), so ``except ValueError`` keeps working; ``except KoboError`` catches
everything Kobo means to report. The tree (``docs/architecture.md`` draws it too)::

    KoboError
    ├── BusError                  (RuntimeError)  common.bus: no router, failed query
    ├── ConfigError               (ValueError)    common.config: bad TOML, --set, flag
    ├── CsvTableError             (ValueError)    common.csvtable: bad CSV table
    ├── FormatError               (ValueError)    common.formats: bad stream/demonstration
    ├── NotPositiveDefiniteError  (ValueError)    common.gaussian: not a covariance
    ├── InvalidCommandError       (ValueError)    services.sim: a command it cannot execute
    ├── ReferenceGenerationError  (RuntimeError)  services.sim: ruckig failed
    ├── StateError                (ValueError)    services.perception: bad state file
    ├── LibraryError              (ValueError)    services.skills: bad library or data
    ├── BadInputError             (ValueError)    services.learner: teacher input refused
    ├── RecordingError            (RuntimeError)  services.bridge: recording unreadable
    ├── ViewerError               (RuntimeError)  services.bridge: viewer did not start
    ├── ConsoleError              (RuntimeError)  services.learner.console: port taken
    └── SecureProfileError        (ValueError)    cli.secure: profile incomplete or exists

A CLI command turns any of them into a one-line ``click`` error.
"""

from __future__ import annotations

__all__ = ["KoboError"]


class KoboError(Exception):
    """Something Kobo reports on purpose; ``str()`` is one line saying what and where."""
