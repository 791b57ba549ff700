"""The ``waves`` command line.

Each subcommand lives in the package that owns it and is imported only when that
subcommand runs, so ``waves workspace`` never pays for Warp, torch or OpenCV.
A subcommand module exposes two functions::

    add_arguments(parser: argparse.ArgumentParser) -> None
    run(args: argparse.Namespace) -> int | None

Register a new one by adding a row to ``SUBCOMMANDS``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help). Modules are imported lazily, except for their
# ``add_arguments`` which is needed to build ``--help``; keep module imports light.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "workspace": (
        "control.workspace_cli",
        "connected-workspace analysis of paper section 4 (FFT autocorrelation, Monte Carlo)",
    ),
    "sim": (
        "membrane_sim.cli",
        "run the membrane simulator demo (standard scene, travelling wave)",
    ),
    "field": ("control.field_cli", "apply a field or primitive to the simulator"),
    "tune-primitive": (
        "control.tune_cli",
        "retune a cell primitive's offset table in the simulator (compass search)",
    ),
    "hardware": (
        "hardware.cli",
        "drive the real array (or 16 emulated boards) and track objects",
    ),
}


def _load(module_name: str):
    return importlib.import_module(module_name)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Build the top-level parser. ``only`` restricts argument building to one subcommand."""
    parser = argparse.ArgumentParser(
        prog="waves",
        description="making-waves: simulate and control a membrane-coupled delta array.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is not None and name != only:
            continue
        try:
            module = _load(module_name)
        except ModuleNotFoundError as exc:
            if exc.name is not None and module_name.startswith(exc.name):
                p.set_defaults(_unavailable=f"'{name}' is not available in this build ({exc})")
                continue
            raise
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # Build only the parser of the requested subcommand so ``waves workspace`` never
    # imports the simulator; ``waves --help`` lists every subcommand without importing any.
    chosen = next((a for a in argv if a in SUBCOMMANDS), None)
    parser = build_parser(only=chosen if chosen is not None else "")
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if getattr(args, "_unavailable", None):
        parser.error(args._unavailable)
    result = args._run(args)
    return int(result or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
