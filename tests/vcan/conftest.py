"""The ``vcan_vm`` fixture: run a shell script where a real ``vcan0`` is up.

On a host with ``vcan0`` the script runs natively; otherwise in the QEMU harness (see harness.py). When
neither is possible the tests skip with the reason, except in CI (``CI=true``), where they must run for
real and so fail with the reason.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from .harness import HarnessUnavailable, VmResult, host_has_vcan0, prepare, run_in_vm, run_native

VcanRunner = Callable[..., VmResult]


@pytest.fixture(scope="session")
def vcan_vm(tmp_path_factory: pytest.TempPathFactory) -> Iterator[VcanRunner]:
    """``run(script, timeout_s=180, out_dir=None, env=None) -> VmResult``; out_dir defaults to a fresh
    temporary folder, visible to the script as ``$OUT``."""
    image, unavailable = None, ""
    if not host_has_vcan0():
        try:
            image = prepare()
        except HarnessUnavailable as exc:
            unavailable = f"no vcan0 on this host and the QEMU harness is unavailable: {exc}"
    if unavailable:  # outside the except block, so the report is the reason alone
        if os.environ.get("CI") == "true":
            pytest.fail(unavailable, pytrace=False)
        pytest.skip(unavailable)

    def run(
        script: str, timeout_s: float = 180.0, out_dir: Path | None = None, env: dict[str, str] | None = None
    ) -> VmResult:
        out = out_dir if out_dir is not None else tmp_path_factory.mktemp("vcan-out")
        if image is None:
            return run_native(script, timeout_s=timeout_s, out_dir=out, env=env)
        return run_in_vm(image, script, timeout_s=timeout_s, out_dir=out, env=env)

    yield run
