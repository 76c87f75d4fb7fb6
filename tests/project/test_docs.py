"""The docs cannot drift: the generated pages (every command and flag, the scenario's declared
settings, the firmware config file, the drive's EDS, the site's home page) are what the code
gives now; the site builds with warnings as errors (a broken link or anchor fails); the README
is a front door whose links all land."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

from fleet_cli import FleetRun

from hil.cli.reference import main as reference_main
from hil.cli.reference import pages

ROOT = Path(__file__).resolve().parents[2]


def test_the_generated_pages_are_what_the_code_gives_now() -> None:
    stale = [name for name, text in pages(ROOT).items() if (ROOT / "docs" / name).read_text() != text]
    assert not stale, f"stale: {stale}; run `make reference`"


def test_a_stale_page_is_named_and_fails_the_check(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    docs = tmp_path / "docs"
    shutil.copytree(ROOT / "docs", docs)
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    assert reference_main(["--check", str(docs)]) == 0
    page = docs / "reference" / "cli.md"
    page.write_text(page.read_text().replace("--robots", "--robot-count", 1))  # a flag renamed by hand
    assert reference_main(["--check", str(docs)]) == 1
    assert "reference/cli.md" in capsys.readouterr().err


def test_every_command_and_flag_is_on_the_cli_page(fleet: FleetRun) -> None:
    """Against --help itself, not the generator: what a user types is what the page lists."""
    page = (ROOT / "docs" / "reference" / "cli.md").read_text()
    top = fleet("--help", timeout=60).stdout
    commands = re.search(r"\{([a-z,-]+)\}", top)
    assert commands is not None
    for cmd in commands[1].split(","):
        assert f"## `fleet {cmd}`" in page
    run = fleet("run", "--help", timeout=60).stdout
    for flag in set(re.findall(r"(--[a-z][a-z-]+)", run)) - {"--help"}:
        assert f"`{flag}`" in page, flag


def test_the_site_builds_with_warnings_as_errors(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, timeout=300, env={"NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert (tmp_path / "site" / "reference" / "cli" / "index.html").exists()


def test_the_readme_is_a_front_door_whose_links_land() -> None:
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text)
    assert len(links) > 20
    missing = [link for link in links if not (ROOT / link).exists()]
    assert not missing, missing
