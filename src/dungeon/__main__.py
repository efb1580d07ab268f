"""`python -m dungeon` runs the CLI."""

from dungeon.cli import main

main()
