"""Traces: candump logs written by canhil and read back for review (decode, statistics, plots)."""
