"""The ``brachiation-cosim`` command line.

Each sub-command lives in its own module, which provides ``configure_parser(parser)`` and
``command(args) -> int``. Bad input raises :class:`~brachiation_cosim.errors.BrachiationError`
(or ``ValueError``/``OSError`` from argument checks) and ends here as a one-line message on
stderr with exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from .errors import BrachiationError

#: sub-command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "build-fmu": ("brachiation_cosim.fmu", "build BrachiationRobot.fmu from the C sources in fmu/"),
    "simulate": ("brachiation_cosim.simulate", "simulate the plant FMU open loop (free swing)"),
    "run": ("brachiation_cosim.run", "closed-loop co-simulation: FMU plant + LMPC controller"),
    "analyze": ("brachiation_cosim.analysis.report", "controllability/linearization report"),
    "limits": (
        "brachiation_cosim.analysis.capture_limits",
        "what a slow grasp allows: apex window and success bound per spacing",
    ),
    "campaign": ("brachiation_cosim.campaign", "Monte Carlo and grid sweeps of runs on Dask"),
    "bench": ("brachiation_cosim.bench", "benchmarks (medians over repeated runs)"),
    "compare": (
        "brachiation_cosim.compare",
        "linear against nonlinear MPC (IPOPT, real-time iteration) on the same tasks",
    ),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own usage errors: one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = _Parser(
        prog="brachiation-cosim",
        description="Simulate and control the three-link brachiation robot: a plant FMU, "
        "linear MPC controllers on ProxSuite, and a controllability analysis.",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, (module_name, help_text) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or only == name:
            module = importlib.import_module(module_name)
            module.configure_parser(sp)
            sp.add_argument(
                "--quiet", action="store_true",
                help="no progress on stderr (otherwise a bar on a terminal, a line per stage "
                "on a pipe)",
            )
            sp.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # Import only the chosen command's module: keeps `--help` and short commands fast.
    chosen = next((a for a in argv if a in COMMANDS), None)
    parser = build_parser(only=chosen)
    args = parser.parse_args(argv)
    if not hasattr(args, "_module"):
        parser.error(f"unknown command {args.command!r}")
    from . import progress
    from .threads import single_threaded

    try:
        with single_threaded(), progress.reporting(quiet=args.quiet):
            status = int(args._module.command(args) or 0)
        sys.stdout.flush()  # here, so that a closed pipe is caught below, not at exit
        return status
    except BrokenPipeError:
        # The reader of our output went away (`... | head`): the work is done; stop quietly.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except (BrachiationError, ValueError, OSError) as exc:
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"brachiation-cosim {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("brachiation-cosim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
