"""``kobo bridge`` (log the bus to Rerun) and ``kobo view`` (open a recording or the stream).

Examples::

    kobo bridge --record runs/session.rrd            # write a recording
    kobo bridge --serve --web-port 9090              # live web viewer on 127.0.0.1
    kobo view runs/session.rrd                       # native viewer on a recording
    kobo view                                        # native viewer on the live stream
    kobo view --web runs/session.rrd                 # web viewer (127.0.0.1) on a recording
    kobo view --web                                  # web viewer on the live stream

``view`` never imports the rerun SDK: it spawns the ``rerun`` CLI bundled with it, with
analytics disabled (:mod:`kobo.services.bridge.viewer`). Every server it starts binds to
``--bind`` (127.0.0.1 unless told otherwise): the native viewer's own gRPC server too,
on ``--grpc-port`` for a file and on a free port when it connects to a live stream.
"""

from __future__ import annotations

import signal
import subprocess
import tempfile
from pathlib import Path
from types import FrameType

import click
import msgspec

from kobo.common.flags import ServiceOptions, service_options
from kobo.services.bridge.config import BridgeConfig
from kobo.services.bridge.viewer import (
    LiveViewer,
    ViewerError,
    free_port,
    grpc_url,
    private_env,
    rerun_binary,
)

__all__ = ["bridge", "compact_command", "native_command", "view"]

_PORT = click.IntRange(1, 65535)


@click.command()
@click.option(
    "--record",
    type=click.Path(dir_okay=False, writable=True, path_type=Path),
    help="Write everything to this .rrd file (completed on stop).",
)
@click.option(
    "--serve/--no-serve",
    default=None,
    help="Serve a live web viewer on 127.0.0.1 [default: from config, off].",
)
@click.option("--web-port", type=_PORT, help="HTTP port of the web viewer [default: 9090].")
@click.option("--grpc-port", type=_PORT, help="gRPC port the bridge streams to [default: 9876].")
@click.option(
    "--viewer-pid-file",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Keep the spawned viewer's pid here (kobo down checks it; a restart stops a leftover).",
)
@service_options
def bridge(
    options: ServiceOptions,
    record: Path | None,
    serve: bool | None,
    web_port: int | None,
    grpc_port: int | None,
    viewer_pid_file: Path | None,
) -> None:
    """Log everything on kobo/<cell>/** to a Rerun recording and/or a live viewer."""
    from kobo.common.service import run_service
    from kobo.services.bridge.recording import RecordingError
    from kobo.services.bridge.service import BridgeService

    config = options.load(BridgeConfig, section="bridge")
    flags = {
        "record_path": None if record is None else str(record),
        "serve": serve,
        "web_port": web_port,
        "grpc_port": grpc_port,
        "viewer_pid_file": None if viewer_pid_file is None else str(viewer_pid_file),
    }
    config = msgspec.structs.replace(config, **{k: v for k, v in flags.items() if v is not None})
    if not config.record_path and not config.serve:
        raise click.UsageError("nothing to do: give --record FILE and/or --serve")
    try:
        code = run_service(BridgeService(config), options.bus)
    except (ViewerError, RecordingError) as exc:
        raise click.ClickException(str(exc)) from exc
    raise SystemExit(code)


@click.command()
@click.argument("source", required=False)
@click.option("--web", is_flag=True, help="Serve the web viewer on 127.0.0.1 and print its URL.")
@click.option("--web-port", type=_PORT, default=9090, show_default=True)
@click.option(
    "--grpc-port",
    type=_PORT,
    default=None,
    help="Port of the live bridge's gRPC proxy [default: 9876]; with a FILE, the port the "
    "file is served on [default: a free one].",
)
@click.option(
    "--bind",
    default="127.0.0.1",
    show_default=True,
    help="Address the viewer's servers listen on (another than loopback opens them to the "
    "network).",
)
def view(source: str | None, web: bool, web_port: int, grpc_port: int | None, bind: str) -> None:
    """Open SOURCE (an .rrd file or a rerun+http:// URL) or the live stream in Rerun."""
    if source is not None and "://" not in source:
        path = Path(source)
        if not path.is_file():
            raise click.UsageError(f"{source}: no such recording")
        source = str(path.resolve())
    if source is None:
        source = grpc_url("127.0.0.1", grpc_port or 9876)
    if bind not in ("127.0.0.1", "localhost", "::1"):
        click.echo(f"warning: the viewer listens on {bind}, beyond this machine", err=True)
    try:
        if web:
            _serve_web(source, web_port, grpc_port, bind)
        else:
            _native(native_command(source, grpc_port, bind))
    except ViewerError as exc:
        raise click.ClickException(str(exc)) from exc


class _TerminatedError(Exception):
    """SIGTERM while serving: unwinds the wait so that the viewer is stopped in one place."""


def _serve_web(source: str, web_port: int, grpc_port: int | None, bind: str) -> None:
    viewer = LiveViewer(
        host=bind, web_port=web_port, grpc_port=grpc_port or free_port(), sources=[source]
    )

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        raise _TerminatedError

    previous = signal.signal(signal.SIGTERM, on_signal)
    code = 0
    try:
        viewer.start()
        click.echo(viewer.url)
        code = viewer.wait()
    except (KeyboardInterrupt, _TerminatedError):
        code = 0
    finally:
        viewer.close()
        signal.signal(signal.SIGTERM, previous)
    if code != 0:
        raise click.ClickException(f"rerun web viewer exited with code {code}")


def native_command(source: str, grpc_port: int | None, bind: str = "127.0.0.1") -> list[str]:
    """The native viewer on ``source``, its own gRPC server on ``bind``.

    The CLI binds that server to 0.0.0.0:9876 unless told: for a file it listens on
    ``grpc_port`` (default a free port), for a live stream (``source`` a gRPC URL, whose
    port ``grpc_port`` already named) on a free port.
    """
    if source.startswith("rerun+"):
        args, port = ["--connect", source], free_port()
    else:
        args, port = [source], grpc_port or free_port()
    return [str(rerun_binary()), *args, "--bind", bind, "--port", str(port)]


def _native(command: list[str]) -> None:
    with tempfile.TemporaryDirectory(prefix="kobo-rerun-") as config_home:
        try:
            code = subprocess.call(command, env=private_env(Path(config_home)))
        except KeyboardInterrupt:
            code = 0
        except OSError as exc:
            raise ViewerError(f"cannot start the rerun viewer: {exc}") from exc
    if code != 0:
        raise click.ClickException(f"rerun viewer exited with code {code}")


@click.command(name="compact")
@click.argument("recording", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--timeout",
    "timeout_s",
    type=click.FloatRange(min=1.0),
    default=3600.0,
    show_default=True,
    help="Seconds the compaction may take; the recording is left as it was after it.",
)
def compact_command(recording: Path, timeout_s: float) -> None:
    """Compact RECORDING in place (rerun rrd optimize): what a bridge stopped before its
    compaction finished leaves to do. A viewer loads few large chunks far faster."""
    from kobo.services.bridge.recording import RecordingError, compact, entity_paths

    if not recording.is_file():
        raise click.UsageError(f"{recording}: no such recording")
    try:
        entity_paths(recording)  # a readable .rrd, or a one-line error naming it
        sizes = compact(recording, timeout_s=timeout_s)
    except (RecordingError, ViewerError) as exc:
        raise click.ClickException(str(exc)) from exc
    if sizes is None:
        raise click.ClickException(f"{recording}: not compacted (rerun rrd optimize failed)")
    before, after = sizes
    click.echo(f"{recording}: {before / 2**20:.1f} MiB -> {after / 2**20:.1f} MiB")
