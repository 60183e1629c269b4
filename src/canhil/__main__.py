"""`python -m canhil` is the `canhil` command."""

try:
    from canhil.cli import entry
except KeyboardInterrupt:  # a signal while the command's modules are still being imported
    raise SystemExit(130) from None

entry()
