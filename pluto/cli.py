"""The ``pluto`` command line: parse, call a library function, print."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from pluto.runtime.errors import PlutoError


def build_parser() -> argparse.ArgumentParser:
    from pluto import commands

    parser = argparse.ArgumentParser(prog="pluto", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    commands.add_all(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except PlutoError as exc:
        print(f"pluto: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pluto: interrupted; no partial output was kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
