"""What a generated results page says about where and when it was made: date, host, versions."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(REPO), "describe", "--always", "--dirty"], capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def stamp() -> str:
    """One Markdown paragraph: the date, the host (CPU model and count, load, OS; never its name or paths) and
    the versions of Python, canhil and the checkout."""
    import canhil

    one, five, _ = os.getloadavg()
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (f"Generated {now} on {os.cpu_count()} × {_cpu_model()} ({platform.system()} {platform.release()}, "
            f"load average {one:.1f} / {five:.1f} at the start), Python {platform.python_version()}, "
            f"canhil {canhil.__version__} at commit `{_commit()}`.")


def canhil_command() -> list[str]:
    """The ``canhil`` of the interpreter that runs this script (its virtual environment)."""
    script = Path(sys.executable).with_name("canhil")
    return [str(script)] if script.exists() else [sys.executable, "-m", "canhil"]
