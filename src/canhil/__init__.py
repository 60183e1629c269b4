"""canhil: a CAN-bus hardware-in-the-loop emulator.

A vehicle-dynamics ECU (plant, sensors, rest of the bus) and a lateral-controller ECU exchange DBC-encoded
frames over python-can; the delay between them comes from bit-exact emulated CAN timing.
"""

__version__ = "0.1.0"
