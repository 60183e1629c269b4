"""The pytest plugin of :mod:`canhil.hil` (entry point ``pytest11``): the ``canhil_hil`` fixture and its options.

``canhil_hil.run(controller, **kw)`` is :func:`canhil.hil.run` (``run_realtime`` likewise), with the bus of
``--canhil-bus PRESET`` and the network of ``--canhil-network FILE.toml`` for runs that name none and a trace
of each run in the test's temporary folder. When a
test fails, its report gets a section with every run's key metrics, faults, verdict and trace, and with
``--canhil-keep-traces DIR`` its traces are copied to ``DIR/<test>/``. Parametrise over buses and scenarios the
ordinary pytest way; ``pytest --junitxml`` then holds the section in each failure.

pytest loads every installed plugin when it starts, also in projects that never use canhil: nothing of canhil's
is imported here until a test asks for the fixture.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path
from typing import Any

import pytest

DEFAULT_BUS = "loaded"
_RUNS = pytest.StashKey[list]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("canhil", "canhil hardware-in-the-loop (the canhil_hil fixture)")
    group.addoption("--canhil-bus", metavar="PRESET", default=None,
                    help=f"bus preset of canhil_hil runs that name none (default: {DEFAULT_BUS})")
    group.addoption("--canhil-network", metavar="FILE.toml", default=None,
                    help="network map of canhil_hil runs that name none (default: the packaged network)")
    group.addoption("--canhil-keep-traces", metavar="DIR", default=None,
                    help="copy the candump traces of every failed test's runs to DIR/<test>/")


class CanhilHil:
    """The ``canhil_hil`` fixture: :meth:`run` and :meth:`run_realtime` are :mod:`canhil.hil`'s, with this
    session's default bus and network and a trace of each run; :attr:`results` are the runs of this test so far."""

    def __init__(self, bus: str, folder: Path, network: str | None = None) -> None:
        self.bus = bus
        self.network = network
        self._folder = folder
        self.results: list[Any] = []

    def run(self, controller: Any, **kwargs: Any) -> Any:
        """:func:`canhil.hil.run` (same arguments; ``bus`` and ``network`` default to ``--canhil-bus`` and
        ``--canhil-network``)."""
        from canhil.hil import run  # here, not at the top: see the module docstring

        return self._record(run(controller, **self._defaults(kwargs)))

    def run_realtime(self, controller: Any, **kwargs: Any) -> Any:
        """:func:`canhil.hil.run_realtime` (same arguments; ``bus`` and ``network`` default to ``--canhil-bus``
        and ``--canhil-network``)."""
        from canhil.hil import run_realtime  # here, not at the top: see the module docstring

        return self._record(run_realtime(controller, **self._defaults(kwargs)))

    def _defaults(self, kwargs: dict[str, Any]) -> dict[str, Any]:
        kwargs.setdefault("bus", self.bus)
        if self.network is not None:
            kwargs.setdefault("network", self.network)
        if kwargs.get("trace") is None:
            name = f"run{len(self.results) + 1}-{kwargs.get('scenario', 'slc')}-{kwargs['bus']}.log"
            kwargs["trace"] = self._folder / re.sub(r"[^\w.-]", "_", name)
        return kwargs

    def _record(self, result: Any) -> Any:
        self.results.append(result)
        return result


@pytest.fixture
def canhil_hil(request: pytest.FixtureRequest, tmp_path: Path) -> CanhilHil:
    """Run a controller in canhil's loop: ``canhil_hil.run(controller, scenario=..., bus=...)`` returns a
    :class:`canhil.hil.RunResult` (metrics, series, floor, verdict, faults)."""
    bus = request.config.getoption("--canhil-bus") or DEFAULT_BUS
    fixture = CanhilHil(bus, tmp_path, request.config.getoption("--canhil-network"))
    request.node.stash[_RUNS] = fixture.results
    return fixture


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    outcome = yield
    report = outcome.get_result()
    results = item.stash.get(_RUNS, None)
    if report.when != "call" or not report.failed or not results:
        return
    keep = item.config.getoption("--canhil-keep-traces")
    texts = []
    for result in results:
        if keep and result.trace is not None and Path(result.trace).is_file():
            folder = Path(keep) / re.sub(r"[^\w.-]+", "_", item.nodeid).strip("_")
            folder.mkdir(parents=True, exist_ok=True)
            kept = folder / Path(result.trace).name
            shutil.copyfile(result.trace, kept)
            texts.append(result.report().replace(f"trace: {result.trace}", f"trace: {kept}"))
        else:
            texts.append(result.report())
    text = "\n".join(texts)
    if hasattr(report.longrepr, "addsection"):  # in the failure itself: the terminal and --junitxml show it
        report.longrepr.addsection("canhil HIL", text)
    else:
        report.sections.append(("canhil HIL", text))
