"""The verdict as a JUnit XML report: one test case per check, so that a CI system shows a controller's verdict
without parsing canhil's text.

A failed check is a ``<failure>`` whose message holds the measured value and its limit; a skipped one is a
``<skipped>`` with the reason. The suite's properties name the run (scenario, bus, controller, u_max) and carry
its key figures. Written with the standard library's ElementTree, in the schema Jenkins, GitLab and
pytest ``--junitxml`` use (``testsuites`` / ``testsuite`` / ``testcase``).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from datetime import datetime, timezone
from typing import Any

from canhil.files import write_text
from canhil.hil.verdict import Verdict


def junit_xml(suite: str, verdict: Verdict, *, properties: Mapping[str, Any] | None = None,
              time_s: float = 0.0) -> str:
    """The report of one run as JUnit XML text; ``suite`` names it (e.g. ``canhil sim slc loaded``)."""
    failures = sum(c.failed for c in verdict)
    skipped = sum(c.status == "skipped" for c in verdict)
    counts = {"tests": str(len(verdict.checks)), "failures": str(failures), "errors": "0", "skipped": str(skipped),
              "time": f"{time_s:.3f}"}
    root = ET.Element("testsuites", {"name": "canhil", **counts})
    stamp = datetime.now(timezone.utc).replace(microsecond=0).isoformat()
    node = ET.SubElement(root, "testsuite", {"name": suite, **counts, "timestamp": stamp})
    if properties:
        props = ET.SubElement(node, "properties")
        for name, value in properties.items():
            ET.SubElement(props, "property", {"name": str(name), "value": "" if value is None else str(value)})
    classname = "canhil." + ".".join(part for part in suite.replace("canhil ", "", 1).split() if part)
    for check in verdict:
        case = ET.SubElement(node, "testcase", {"classname": classname, "name": check.name, "time": "0"})
        if check.failed:
            detail = f"value {check.value!r}, limit {check.limit!r}"
            failure = ET.SubElement(case, "failure", {"message": check.message, "type": "CheckFailed"})
            failure.text = f"{check.message}\n{detail}"
        elif check.status == "skipped":
            ET.SubElement(case, "skipped", {"message": check.message})
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def write_junit(path: str | os.PathLike[str], suite: str, verdict: Verdict, *,
                properties: Mapping[str, Any] | None = None, time_s: float = 0.0) -> None:
    """Write :func:`junit_xml` to ``path`` (through a temporary file: a reader never sees half a report)."""
    write_text(path, junit_xml(suite, verdict, properties=properties, time_s=time_s), "JUnit report")
