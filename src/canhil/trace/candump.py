"""The candump grammar and writer as the trace tools use them; they live in :mod:`canhil.bus.candump` and
:mod:`canhil.bus.tracelog` (the bus writes traces, and ``Frame`` parses and prints candump text)."""

from canhil.bus.candump import (
    CAN_EFF_MASK,
    CAN_ERR_FLAG,
    CAN_SFF_MASK,
    BadLine,
    LogFrame,
    candump_line,
    format_frame,
    parse_line,
)
from canhil.bus.tracelog import CandumpWriter, frame_text

__all__ = ["CAN_EFF_MASK", "CAN_ERR_FLAG", "CAN_SFF_MASK", "BadLine", "CandumpWriter", "LogFrame", "candump_line",
           "format_frame", "frame_text", "parse_line"]
