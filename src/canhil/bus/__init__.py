"""The emulated CAN bus: frame bits on the wire, the arbitration engine, restbus traffic, faults,
statistics and response-time analysis. Imports nothing from vehicle, control or codec; time is counted in
bit times."""
