"""Packaging metadata: every declared runtime dependency is imported by the installed
package (none declared and unused), the license file matches the declared licence, and
the version the commands report is the distribution's."""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
# distribution name -> the module it installs
IMPORT_NAME = {"drake": "pydrake", "PyYAML": "yaml", "pyserial": "serial", "python-can": "can",
               "websocket-client": "websocket", "dask": "distributed"}  # dask[distributed]: its scheduler
PACKAGE_DIRS = ("catheter_drake", "devices", "teleop")


def _dist(req: str) -> str:
    return re.split(r"[<>=!~;\[ ]", req, maxsplit=1)[0]


def _sources() -> str:
    return "\n".join(p.read_text() for d in PACKAGE_DIRS for p in (ROOT / d).rglob("*.py"))


def test_every_runtime_dependency_is_imported_by_the_package():
    src = _sources()
    for req in PYPROJECT["project"]["dependencies"]:
        dist = _dist(req)
        mod = IMPORT_NAME.get(dist, dist.lower().replace("-", "_"))
        assert re.search(rf"^\s*(import|from) {re.escape(mod)}\b", src, re.M), f"{dist} is declared but unused"


def test_qpsolvers_is_not_a_dependency_and_pyproject_says_why():
    deps = [_dist(r) for r in PYPROJECT["project"]["dependencies"]]
    assert "qpsolvers" not in deps
    text = (ROOT / "pyproject.toml").read_text()
    assert "No qpsolvers" in text and "proxsuite" in text
    assert not re.search(r"^\s*(import|from) qpsolvers\b", _sources(), re.M)


def test_license_file_matches_the_declared_licence():
    assert PYPROJECT["project"]["license"] == "BSD-3-Clause"
    assert PYPROJECT["project"]["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License")
    assert "Copyright (c) 2026, the catheter_drake developers" in text
    assert "Neither the name of the copyright holder nor the names of its" in text  # clause 3


def test_version_helper_reports_the_distribution_version():
    from importlib.metadata import version

    from catheter_drake.cli.common import package_version
    assert package_version() == version("catheter_drake") == PYPROJECT["project"]["version"]


def test_changelog_has_an_unreleased_section():
    text = (ROOT / "CHANGELOG.md").read_text()
    assert text.startswith("# Changelog")
    assert "keepachangelog.com" in text
    assert re.search(r"^## \[Unreleased\]$", text, re.M)
