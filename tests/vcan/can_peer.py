"""One side of a two-process python-can exchange over SocketCAN, run as its own OS process.

``echo`` answers every ping frame with a pong frame carrying the same payload; ``send`` sends pings one at a
time and waits for each pong. Each prints a JSON summary on stdout for the test to check. Frame ids and
payloads come from :func:`payload` so the test knows exactly what must have crossed the bus.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import can

PING_ID = 0x100
PONG_ID = 0x200


def payload(i: int) -> bytes:
    """Frame i's payload: lengths cycle through 0..8 so every classic DLC crosses the bus."""
    return bytes((i * 7 + k) & 0xFF for k in range(i % 9))


def _bus(channel: str, accept_id: int) -> can.BusABC:
    return can.Bus(
        interface="socketcan", channel=channel,
        can_filters=[{"can_id": accept_id, "can_mask": 0x7FF, "extended": False}],
    )


def _frame(arbitration_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, check=True)


def echo(channel: str, count: int, ready: Path, timeout_s: float) -> dict:
    """Answer ``count`` pings; touch ``ready`` once the socket is bound so the sender can start."""
    received = []
    with _bus(channel, PING_ID) as bus:
        ready.touch()
        while len(received) < count:
            msg = bus.recv(timeout=timeout_s)
            if msg is None:
                break
            received.append(bytes(msg.data).hex())
            bus.send(_frame(PONG_ID, bytes(msg.data)))
    return {"role": "echo", "received": received}


def send(channel: str, count: int, timeout_s: float) -> dict:
    """Send ``count`` pings, each after the previous pong, and record what came back and how fast."""
    pongs, rtts_ms = [], []
    with _bus(channel, PONG_ID) as bus:
        for i in range(count):
            start = time.perf_counter()
            bus.send(_frame(PING_ID, payload(i)))
            msg = bus.recv(timeout=timeout_s)
            if msg is None:
                break
            rtts_ms.append((time.perf_counter() - start) * 1e3)
            pongs.append(bytes(msg.data).hex())
    rtts = sorted(rtts_ms) or [float("nan")]
    return {
        "role": "send",
        "pongs": pongs,
        "rtt_ms_median": statistics.median(rtts),
        "rtt_ms_p99": rtts[min(len(rtts) - 1, int(0.99 * len(rtts)))],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("role", choices=["echo", "send"])
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--count", type=int, required=True)
    parser.add_argument("--ready", type=Path, help="echo: file to create once listening")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for any one frame")
    args = parser.parse_args(argv)
    if args.role == "echo":
        if args.ready is None:
            parser.error("echo needs --ready")
        result = echo(args.channel, args.count, args.ready, args.timeout)
    else:
        result = send(args.channel, args.count, args.timeout)
    json.dump(result, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
