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

from .guests import Guest, GuestPool
from .harness import HarnessUnavailable, VmResult, host_has_vcan0, prepare, run_in_vm, run_native

VcanRunner = Callable[..., VmResult]
GUEST_ORDER = pytest.StashKey[list[Guest]]()
CONCURRENT_GUESTS = 3  # in QEMU guests, each with its own vcan0 (see guests.py)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The guests of the selected vcan0 modules, in the order their tests run."""
    order: list[Guest] = []
    for item in items:
        guest = getattr(getattr(item, "module", None), "GUEST", None)
        if isinstance(guest, Guest) and guest not in order:
            order.append(guest)
    config.stash[GUEST_ORDER] = order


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


@pytest.fixture(scope="session")
def vcan_guests(vcan_vm: VcanRunner, tmp_path_factory: pytest.TempPathFactory,
                request: pytest.FixtureRequest) -> Iterator[Callable[[Guest], Path]]:
    """``result(GUEST) -> Path``: the output folder of a module's guest run (see guests.py)."""
    # in QEMU each guest has a vcan0 of its own; the host's one vcan0 takes one script at a time
    concurrent = 1 if host_has_vcan0() else CONCURRENT_GUESTS
    pool = GuestPool(vcan_vm, tmp_path_factory.mktemp, request.config.stash.get(GUEST_ORDER, []), concurrent)
    try:
        yield pool.result
    finally:
        pool.close()
