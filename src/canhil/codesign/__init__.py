"""Network and controller designed together: from a bus's worst-case loop delay to a certified controller,
and, when the bus allows none, the network changes that would (see :mod:`canhil.codesign.flow`)."""
