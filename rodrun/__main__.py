"""`python -m rodrun` = the `rodrun` command."""

from .cli import main

main()
