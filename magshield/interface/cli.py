"""The ``magshield`` command line: one entry point, one module per subcommand.

Subcommand modules live in :mod:`magshield.interface.commands` and are imported only when used,
so ``magshield clips`` does not pay for importing torch. Each module defines
``add_arguments(parser: argparse.ArgumentParser) -> None`` and ``run(args) -> int | None``;
its docstring's first paragraph is the subcommand's ``--help`` description.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# name -> (module under magshield.interface.commands, one-line summary). Order = help order.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "the main job: built-in clip through the office scene, every method, report"),
    "clips": ("clips", "list the built-in procedural motion clips"),
    "simulate": ("simulate", "play a clip through a scene and write a Recording (.npz)"),
    "scenes": ("scenes", "list the shipped magnetic scenes"),
    "scene": ("scene", "summarise one scene and draw its disturbance map (PNG)"),
    "run": ("run", "run a method (baseline, detector, magshield, gyro-only, ...) on a Recording"),
    "synth": ("synth", "synthesise sharded training data for the yaw corrector"),
    "train": ("train", "train the neural yaw corrector from synthesised shards"),
    "train-poser": ("train_poser", "train the built-in inertial poser on simulated clips"),
    "bench": ("bench", "run a scenario suite (magshield/suites/*.toml) and write a report"),
    "view": ("view", "open a rerun recording (.rrd) in the viewer"),
}

_EPILOG = """\
typical session:
  magshield clips                                   # what motions are built in
  magshield scenes                                  # what rooms are shipped
  magshield simulate --clip walk_turns --scene office --sensor consumer --out rec.npz
  magshield run rec.npz --method magshield --out readings.npz
  magshield bench ablation --out out/ablation       # tables, plots, report.md
  magshield demo                                    # all of the above on the default clip

Run 'magshield COMMAND --help' for the options of one command.
"""


class _OneLineParser(argparse.ArgumentParser):
    """A subcommand parser whose usage errors are one line on stderr (exit 2)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser; with ``command``, only that subcommand's module is imported."""
    parser = argparse.ArgumentParser(
        prog="magshield",
        description="MagShield bench: simulate body-worn IMUs in magnetically disturbed rooms, "
        "run MagShield and its peers, and score every stage against the truth.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from magshield import __version__

    parser.add_argument("--version", action="version", version=f"magshield {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_OneLineParser)
    for name, (mod, summary) in COMMANDS.items():
        if name == command:
            module = importlib.import_module(f"magshield.interface.commands.{mod}")
            doc = (module.__doc__ or summary).strip()
            p = sub.add_parser(
                name, help=summary, description=doc,
                formatter_class=argparse.RawDescriptionHelpFormatter,
            )
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
        else:
            sub.add_parser(name, help=summary, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else None)
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help / --version (0) or a usage error (2, one line printed)
        return e.code if isinstance(e.code, int) else 2
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 0 if args.command is None else 2
    return _run_command(args)


#: Exit status: bad input (a named error, a bad flag), a run that failed, Ctrl-C.
EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED = 2, 1, 130


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text


def _run_command(args: argparse.Namespace) -> int:
    """Run one subcommand: its return code, or one line on stderr and the exit status.

    Bad input (any :class:`magshield.errors.InputError`, or a ValueError) exits 2, a failed run
    (:class:`~magshield.errors.RunError`, an OSError while writing, running out of memory)
    exits 1, Ctrl-C exits 130.
    Anything else is a bug and keeps its traceback."""
    from magshield.errors import InputError, RunError

    name = f"magshield {args.command}"
    try:
        rc = args._run(args)
    except KeyboardInterrupt:
        print(f"\n{name}: interrupted; finished outputs are kept, nothing half-written is left",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except (InputError, ValueError) as e:  # a plain ValueError: a value the code refused
        print(f"{name}: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (RunError, OSError) as e:
        print(f"{name}: failed: {_one_line(e)}", file=sys.stderr)
        return EXIT_FAILED
    except MemoryError as e:  # a run larger than this machine (e.g. a huge duration x rate)
        print(f"{name}: failed: out of memory ({_one_line(e)}); try a shorter --duration or a "
              "lower rate", file=sys.stderr)
        return EXIT_FAILED
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
