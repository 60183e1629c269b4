"""`python -m canhil` is the `canhil` command."""

from canhil.cli import entry

entry()
