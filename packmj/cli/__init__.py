"""``packmj`` command line: thin wrappers over the library. Bad input: one line on stderr, exit code 2.

One module per command (or family of commands), each with ``register(subparsers)`` adding its parser(s) and
``set_defaults(func=cmd_...)``: :mod:`~packmj.cli.simulate` (simulate, gait), :mod:`~packmj.cli.replay` (replay,
inspect), :mod:`~packmj.cli.report`, :mod:`~packmj.cli.view`, :mod:`~packmj.cli.discover`,
:mod:`~packmj.cli.synth`, :mod:`~packmj.cli.rig` (rig simulate, identify rig, identify gait) and
:mod:`~packmj.cli.demo`; :mod:`~packmj.cli.common` holds what they share (option groups, path checks).
"""

from __future__ import annotations

import argparse
import sys

from packmj.cli import demo, discover, replay, report, rig, simulate, synth, view
from packmj.errors import PackmjError
from packmj.version import __version__

#: The command modules, in the order ``packmj --help`` lists their commands.
COMMANDS = (simulate, replay, report, view, discover, synth, rig, demo)


def build_parser() -> argparse.ArgumentParser:
    """The ``packmj`` argument parser, with every command's subparser.

    Returns
    -------
    argparse.ArgumentParser
        Parsed arguments carry ``func``, the command's ``cmd_*`` function, which takes them.
    """
    p = argparse.ArgumentParser(prog="packmj", description="Backpack-bearer interaction forces during walking "
                                "(Ren, Jones & Howard 2013) computed with MuJoCo from trunk motion.")
    p.add_argument("--version", action="version", version=f"packmj {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    for module in COMMANDS:
        module.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one ``packmj`` command.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after ``packmj`` (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code: the command's (0: done), or 2 when the input is bad (a :class:`~packmj.errors.PackmjError`
        or an ``OSError``, said in one line ``packmj: error: ...`` on stderr). Usage errors exit through argparse
        (``SystemExit`` 2) as usual.
    """
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except PackmjError as e:
        print(f"packmj: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"packmj: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
