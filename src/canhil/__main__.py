"""`python -m canhil` is the `canhil` command."""

from canhil.cli import main

raise SystemExit(main())
