"""``fleet test --junit FILE``: JUnit XML as Jenkins, GitLab and GitHub's test reporters read it.
One ``<testcase>`` per scenario; one ``<failure>`` per failed check, its message the measured
value against the bound; an ``<error>`` for a run whose processes failed, with the tail of its
output; the run directory as a property and in ``<system-out>``; a check not measured in this
run listed in ``<system-out>``, never as a pass."""

from __future__ import annotations

import re
import socket
import xml.etree.ElementTree as ET
from datetime import UTC, datetime
from pathlib import Path

from hil.suite.runner import ERROR, FAILED, NOT_RUN, Outcome

# What XML 1.0 cannot carry (control characters, lone surrogates), and terminal colour codes.
_NOT_XML = re.compile("[^\u0009\u000a\u000d\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
_ANSI = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")


def clean(text: str) -> str:
    """Text as XML 1.0 can hold it: colour codes dropped, other characters it cannot carry as '?'."""
    return _NOT_XML.sub("?", _ANSI.sub("", text))


def _measured(v: dict[str, object]) -> str:
    value = v["value"]
    return "no value" if value is None else f"{value:g}"


def _case(o: Outcome, suite: str) -> ET.Element:
    tc = ET.Element("testcase", classname=clean(suite), name=o.case.label, time=f"{o.seconds:.3f}")
    if Path(o.case.arg).is_file():
        tc.set("file", clean(o.case.arg))
    props = ET.SubElement(tc, "properties")
    ET.SubElement(props, "property", name="run_dir", value=clean(str(o.run_dir)))
    ET.SubElement(props, "property", name="scenario", value=clean(o.case.arg))
    if o.exit_code is not None:
        ET.SubElement(props, "property", name="exit_code", value=str(o.exit_code))
    checks = (o.report or {}).get("checks", {}).get("checks", [])
    if o.status == NOT_RUN:
        ET.SubElement(tc, "skipped", message=o.why())
    elif o.status == ERROR:
        e = ET.SubElement(tc, "error", message=clean(f"the run failed ({o.why()})"), type="run")
        e.text = clean(f"run directory: {o.run_dir}\n--- the end of its output ({o.log}):\n{o.log_tail()}\n")
    elif o.status == FAILED:
        # A <failure> per failed check; the first one's text lists them all, for the reporters
        # that show only a test case's first failure (Jenkins, GitHub's action-junit-report).
        failed = [v for v in checks if v["status"] == "fail"]
        said = [f"{v['name']}: measured {_measured(v)}, bound {v['bound']}" for v in failed]
        for k, (v, line) in enumerate(zip(failed, said)):
            f = ET.SubElement(tc, "failure", message=clean(line), type="check")
            f.text = clean("\n".join(said) if k == 0 else line + (f" ({v['why']})" if v["why"] else "")) + "\n"
    lines = [f"run directory: {o.run_dir}"]
    if o.advisory:
        lines.append(f"checks advisory: {o.advisory}")
    lines += [f"{v['name']}: {v['status']}, measured {_measured(v)}, bound {v['bound']}"
              + (f" ({v['why']})" if v["status"] == "not measured" else "") for v in checks]  # fmt: skip
    if not checks:
        lines.append("no [checks] in this scenario: it passes if it runs")
    ET.SubElement(tc, "system-out").text = clean("\n".join(lines)) + "\n"
    return tc


def write(outcomes: list[Outcome], path: Path, suite: str, seconds: float) -> None:
    """The whole set as one ``<testsuite>`` inside ``<testsuites>``."""
    counts = {
        "tests": str(len(outcomes)),
        "failures": str(sum(o.status == FAILED for o in outcomes)),
        "errors": str(sum(o.status == ERROR for o in outcomes)),
        "skipped": str(sum(o.status == NOT_RUN for o in outcomes)),
        "time": f"{seconds:.3f}",
    }
    root = ET.Element("testsuites", {"name": "fleet test"} | {k: v for k, v in counts.items() if k != "skipped"})
    when = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S")
    ts = ET.SubElement(root, "testsuite", {"name": clean(suite), "timestamp": when, "hostname": socket.gethostname()} | counts)
    for o in outcomes:
        ts.append(_case(o, suite))
    ET.indent(root)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
