"""The ``pluto`` command line: parse, call a library function, print.

Every command ends in exit 0 (done), 1 (``pluto data check`` found errors) or
2 with one line on stderr: a :class:`PlutoError` (bad input, said what to
fix), or, at this boundary, an ``OSError`` / ``ValueError`` the library did
not turn into one (the line names the file), or a missing optional package
(the line names the extra to install). ``PLUTO_TRACEBACK=1`` re-raises those
last ones with their traceback, for debugging.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from pluto.runtime.errors import PlutoError

# optional top-level modules → the extra of pyproject.toml that installs them
EXTRAS = {"torch": "train", "onnx": "train", "onnxruntime": "train", "matplotlib": "plot",
          "can": "hil", "cantools": "hil", "serial": "hil"}


def build_parser() -> argparse.ArgumentParser:
    from pluto import commands

    parser = argparse.ArgumentParser(prog="pluto", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    commands.add_all(sub)
    return parser


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def boundary_message(exc: Exception, args: argparse.Namespace) -> str | None:
    """The one line for an exception that reached the CLI, or ``None`` if it is a bug to show."""
    if isinstance(exc, PlutoError):
        return _first_line(exc)
    if isinstance(exc, ImportError) and (exc.name or "").split(".")[0] in EXTRAS:
        top = (exc.name or "").split(".")[0]
        return (f"{args.command} needs {top}, which is not installed; install the "
                f"'{EXTRAS[top]}' extra: pip install -e '.[{EXTRAS[top]}]'")
    if isinstance(exc, OSError):
        names = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
        where = " → ".join(names) or _paths(args)
        return f"{where}: {exc.strerror or _first_line(exc)}"
    if isinstance(exc, ValueError):
        return f"{_paths(args)}: {type(exc).__name__}: {_first_line(exc)}"
    return None


def _paths(args: argparse.Namespace) -> str:
    """The command's file and folder arguments (what a ValueError must have come from)."""
    paths = [str(v) for v in vars(args).values() if isinstance(v, Path)]
    return ", ".join(paths) or f"pluto {args.command}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("pluto: interrupted; no partial output was kept", file=sys.stderr)
        return 130
    except Exception as exc:
        line = boundary_message(exc, args)
        if line is None or (not isinstance(exc, PlutoError) and os.environ.get("PLUTO_TRACEBACK")):
            raise
        print(f"pluto: error: {line}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
