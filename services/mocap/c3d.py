"""One marker of a C3D motion-capture file as a wrist stream (pure: no transport).

C3D is the file standard that Vicon, Qualisys and OptiTrack export; it is read with
``ezc3d``. ``POINT:DATA`` holds ``(4, markers, frames)`` (x, y, z, 1) in ``POINT:UNITS``
(mm unless the file says otherwise), sampled at ``POINT:RATE`` Hz. Labels are
``Subject:Marker`` when the exporter names subjects (Vicon), else plain marker names.

Gaps: a marker the cameras did not see in a frame (occluded) is stored as NaN, with a
negative residual, or -- by some exporters -- as exactly (0, 0, 0). Such frames are dropped
and counted, never sent as positions; the kept frames keep their own times, so a consumer
sees the gap in the stamps.

Frame of reference: the lab's (the mocap system's calibration). Kobo's consumers expect
the robot base frame: calibrate the mocap origin onto the robot base, or transform first.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kobo.common.formats import FormatError, WristStream

__all__ = ["C3DMarker", "read_c3d_marker"]

_TO_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


@dataclass(frozen=True)
class C3DMarker:
    """One marker's samples (metres, seconds from the first frame) and what was dropped."""

    label: str
    stream: WristStream
    rate_hz: float
    frames: int  # frames in the file
    gaps: int  # frames dropped: the marker was not seen
    units: str  # as the file gave them


def _label_matches(label: str, marker: str, subject: str | None) -> bool:
    prefix, sep, name = label.strip().rpartition(":")
    if subject is not None and sep:
        return prefix == subject and name == marker
    return (name if sep else label.strip()) == marker


def read_c3d_marker(path: Path | str, marker: str, subject: str | None = None) -> C3DMarker:
    """The samples of ``marker`` (of ``subject``, for ``Subject:Marker`` labels).

    Raises :class:`FormatError` naming the file for an unreadable file, an unknown or
    ambiguous marker, unknown units or a marker that is never seen.
    """
    import ezc3d  # type: ignore[import-untyped]

    try:
        c3d = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises RuntimeError/IOError/ValueError for bad files
        raise FormatError(f"{path}: not a readable C3D file ({exc})") from exc
    point = c3d["parameters"]["POINT"]
    labels = [str(x) for x in point["LABELS"]["value"]]
    matches = [i for i, label in enumerate(labels) if _label_matches(label, marker, subject)]
    who = f"{subject}:{marker}" if subject else marker
    if not matches:
        raise FormatError(f"{path}: no marker {who!r} (markers: {', '.join(labels) or 'none'})")
    if len(matches) > 1:
        names = ", ".join(labels[i] for i in matches)
        raise FormatError(f"{path}: marker {who!r} is ambiguous ({names}); give --subject")
    units_given = [str(u) for u in point["UNITS"]["value"]] if "UNITS" in point else []
    units = (units_given[0].strip().lower() if units_given else "") or "mm"  # C3D's default
    if units not in _TO_M:
        raise FormatError(f"{path}: POINT:UNITS {units!r} is not one of mm, cm, m")
    rate_hz = float(np.asarray(point["RATE"]["value"]).reshape(-1)[0])
    if not rate_hz > 0:
        raise FormatError(f"{path}: POINT:RATE {rate_hz} is not positive")
    index = matches[0]
    xyz: npt.NDArray[np.float64] = np.asarray(c3d["data"]["points"][:3, index, :], float).T
    frames = xyz.shape[0]
    seen = np.isfinite(xyz).all(axis=1) & ~(xyz == 0.0).all(axis=1)
    residuals = c3d["data"].get("meta_points", {}).get("residuals")
    if residuals is not None and np.asarray(residuals).shape[-1] == frames:
        seen &= np.asarray(residuals)[0, index, :] >= 0.0
    if not seen.any():
        raise FormatError(f"{path}: marker {labels[index]!r} is never seen ({frames} frames)")
    times_s = np.flatnonzero(seen) / rate_hz
    stream = WristStream(times_s, xyz[seen] * _TO_M[units])
    return C3DMarker(labels[index], stream, rate_hz, frames, int(frames - seen.sum()), units)
