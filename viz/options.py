"""The recording options shared by ``swarm simulate``, ``swarm run`` and
``python -m rangeswarm.viz``, and the file options of ``swarm figures`` and ``swarm plot``.

Pure argparse: importing this module does not import rerun.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from urllib.parse import urlsplit

RECORDING = "session.rrd"
FORMATS = ("png", "pdf", "svg")  # what `swarm figures` and `swarm plot` write
VIEWER_SCHEMES = ("rerun", "rerun+http", "rerun+https")  # what rerun's gRPC sink takes


def path_text(text: str) -> str:
    """A path option's value: refused if empty (``--out ''`` is not "no --out")."""
    if not text:
        raise argparse.ArgumentTypeError("expected a path, got an empty string")
    return text


def viewer_url(text: str) -> str:
    """A running viewer's address, e.g. rerun+http://127.0.0.1:9876/proxy (checked here, so
    that a typo is one line before anything runs, not a failure of the recorder)."""
    try:
        parts = urlsplit(text)
        ok = parts.scheme in VIEWER_SCHEMES and bool(parts.hostname) and parts.port is not None
    except ValueError:
        ok = False
    if not ok:
        raise argparse.ArgumentTypeError(
            f"{text!r}: not a viewer address (expected e.g. rerun+http://127.0.0.1:9876/proxy)")
    return text


def port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 < value < 65536:
        raise argparse.ArgumentTypeError(f"expected a port in 1..65535, got {value}")
    return value


def add_record_options(
    parser: argparse.ArgumentParser, viewer_flags: tuple[str, ...] = ("--connect", "--viewer"),
    many_viewers: bool = False,
) -> None:
    """--record FILE.rrd, --no-record, --live (with its ports), and the viewer URL
    (``--connect`` on the swarm commands; ``python -m rangeswarm.viz`` uses --connect for the Zenoh
    router, and takes ``--viewer`` more than once: ``many_viewers``)."""
    g = parser.add_argument_group("recording (Rerun)")
    g.add_argument("--record", metavar="FILE.rrd", type=path_text,
                   help=f"recording file (default: {RECORDING} in the run directory); its "
                   "directory must exist (or be the run directory)")
    g.add_argument("--no-record", action="store_true", help="write no recording")
    g.add_argument("--live", action="store_true",
                   help="show the run in a new viewer (native if DISPLAY is set, else the "
                   "web viewer on 127.0.0.1), its address and how to stop it printed; it goes "
                   "on after the run")
    g.add_argument("--viewer-port", type=port, metavar="PORT",
                   help="--live: the viewer's gRPC port (default: a free one)")
    g.add_argument("--web-port", type=port, metavar="PORT",
                   help="--live without DISPLAY: the web viewer's port (default: a free one); "
                   "with both ports fixed an SSH tunnel can forward them: ssh -L WEB:127.0.0.1:"
                   "WEB -L PORT:127.0.0.1:PORT HOST")
    g.add_argument(*viewer_flags, dest="viewer", metavar="URL", type=viewer_url,
                   action="append" if many_viewers else "store",
                   help="also stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")


def record_path(args: argparse.Namespace, run_dir: Path) -> Path | None:
    """The .rrd to write for these options (None with --no-record)."""
    if args.no_record:
        return None
    return Path(args.record) if args.record else run_dir / RECORDING


def check_record(args: argparse.Namespace) -> None:
    """VizError unless ``--record`` names a regular file (or none yet) in a directory that
    exists or is the run's ``--out``: no directory is created for it, and a device such as
    /dev/full is refused."""
    if args.no_record or not args.record:
        return
    path = Path(args.record)
    if path.is_dir():
        raise VizError(f"--record {path}: is a directory (give a file, e.g. {path}/run.rrd)")
    if path.exists() and not path.is_file():
        raise VizError(f"--record {path}: not a regular file")
    parent = path.parent
    out = getattr(args, "out", None)
    if parent.is_dir() or (out and parent.resolve() == Path(out).resolve()):
        return
    raise VizError(f"--record {path}: {parent} is not a directory (it is not created)")


def live_ports(args: argparse.Namespace) -> tuple[int | None, int | None]:
    """(--viewer-port, --web-port) of these options (None: a free port)."""
    return getattr(args, "viewer_port", None), getattr(args, "web_port", None)


def wants_recording(args: argparse.Namespace) -> bool:
    """Whether the options ask for any sink at all."""
    return not args.no_record or bool(args.live) or bool(args.viewer)


def viz_args(args: argparse.Namespace, run_dir: Path) -> list[str]:
    """The arguments of ``python -m rangeswarm.viz`` (after --connect and --run) for these
    options."""
    out: list[str] = []
    path = record_path(args, run_dir)
    if path is not None:
        out += ["--record", str(path)]
    if args.live:
        out.append("--live")
        for flag, value in zip(("--viewer-port", "--web-port"), live_ports(args), strict=True):
            if value is not None:
                out += [flag, str(value)]
    if args.viewer:
        out += ["--viewer", str(args.viewer)]
    return out


def formats(text: str) -> list[str]:
    """``"png,svg"`` -> ["png", "svg"] (from FORMATS)."""
    chosen = [f.strip().lower() for f in text.split(",") if f.strip()]
    bad = [f for f in chosen if f not in FORMATS]
    if bad or not chosen:
        raise argparse.ArgumentTypeError(f"formats from {', '.join(FORMATS)}, got {text!r}")
    return list(dict.fromkeys(chosen))


def _number(text: str, low: float, high: float, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"expected {low:g} to {high:g}{what}, got {text}")
    return value


def dpi(text: str) -> float:
    return _number(text, 10.0, 2400.0, " dots per inch")


def fraction(text: str) -> float:
    return _number(text, 0.0, 100.0, "")


def add_figure_options(p: argparse.ArgumentParser, default_formats: list[str]) -> None:
    """--format and --dpi, shared by ``swarm figures`` and ``swarm plot``."""
    p.add_argument("--format", type=formats, default=default_formats, metavar="F[,F]",
                   help=f"png, pdf, svg (default {','.join(default_formats)})")
    p.add_argument("--dpi", type=dpi, default=150.0,
                   help="resolution of PNG files (default %(default)g)")


class VizError(Exception):
    """A user-facing failure of a viz command (printed as one line by the CLI)."""
