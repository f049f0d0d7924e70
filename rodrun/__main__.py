"""`python -m rodrun` = the `rodrun` command (also its console-script entry point).

The signal handlers are installed before anything else is imported (typer, the CLI, numpy): a
SIGINT/SIGTERM from here on ends the command with exit code 130 and one line (rodrun.signals).
"""

from __future__ import annotations


def main() -> None:
    from . import signals

    signals.install()
    from .cli import main as cli_main

    cli_main()


if __name__ == "__main__":
    main()
