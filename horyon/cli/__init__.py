"""The ``horyon`` command. Each subcommand is a module in this package exposing
``register(subparsers)``; it is discovered automatically so stages stay independent.

Exit codes: 0 success, 1 the command's own "no result" (e.g. ``estimate`` found no pose), 2 bad input
(a one-line message naming the argument or file), 3 an unexpected error (a one-line message; the
traceback with ``horyon --debug COMMAND``), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

# Idle OpenMP threads must sleep, not spin: on a shared or small CPU spinning workers made torch
# calls up to ~70x slower (measured with `horyon bench registration`). Set before torch loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from horyon.errors import HoryonInputError


UNEXPECTED_ERROR = 3


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="horyon", description="Open-vocabulary relative object 6D pose estimation (Horyon)."
    )
    from horyon import __version__

    parser.add_argument("--version", action="version", version=f"horyon {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an unexpected error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        module.register(sub)
    return parser


#: options whose value may start with "-" (a box at x < 0): argparse would read "-10,5,20,20" as an option
DASH_VALUE_OPTIONS = ("--anchor-box", "--query-box")


def attach_dash_values(argv: list[str]) -> list[str]:
    """``["--anchor-box", "-10,5,20,20"]`` → ``["--anchor-box=-10,5,20,20"]`` for :data:`DASH_VALUE_OPTIONS`."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] in DASH_VALUE_OPTIONS and i + 1 < len(argv) and argv[i + 1][:1] == "-" and argv[i + 1][1:2].isdigit():
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(attach_dash_values(list(sys.argv[1:] if argv is None else argv)))
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        code = args.func(args)
    except HoryonInputError as exc:
        print(f"horyon {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"horyon {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - every other failure gets its own exit code, not "no result"
        if args.debug:
            raise
        print(f"horyon {args.command}: unexpected error: {type(exc).__name__}: {exc} "
              "(run `horyon --debug ...` for the traceback)", file=sys.stderr)
        return UNEXPECTED_ERROR
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
