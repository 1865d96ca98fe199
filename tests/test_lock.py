"""The lock is the install: it must agree with pyproject.toml, and pip's export must agree with it."""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from tests.conftest import REPO

UV = shutil.which("uv") or str(Path(sys.executable).with_name("uv"))
EXPORT = ["export", "--frozen", "--extra", "dev", "--no-emit-project", "--no-header", "--format", "requirements-txt"]


def _uv(*args: str) -> subprocess.CompletedProcess:
    if not Path(UV).exists():
        pytest.fail("uv is missing: it is in the dev extra (requirements.lock); install from the lock")
    return subprocess.run([UV, *args], cwd=REPO, capture_output=True, text=True, timeout=120)


def test_the_lock_satisfies_pyproject():
    """`uv lock --check` fails when pyproject.toml changed and the lock was not re-resolved (`.ci/lock`)."""
    done = _uv("lock", "--check", "--offline")
    assert done.returncode == 0, f"uv.lock is stale; run .ci/lock\n{done.stderr}"


def test_the_pip_export_is_the_lock():
    done = _uv(*EXPORT)
    assert done.returncode == 0, done.stderr
    assert done.stdout == (REPO / "requirements.lock").read_text(), "requirements.lock is stale; run .ci/lock"


def test_every_exported_requirement_is_pinned_with_hashes():
    text = (REPO / "requirements.lock").read_text()
    entries = [e for e in text.replace("\\\n", " ").splitlines() if e.strip() and not e.lstrip().startswith("#")]
    assert entries
    for entry in entries:
        name = entry.split()[0]
        assert "==" in name and "--hash=sha256:" in entry, entry


def test_the_tools_that_judge_the_code_are_pinned_exactly():
    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    pinned = {req.split("==")[0]: req for req in extras["test"] + extras["dev"] if not req.startswith("roar")}
    for tool in ("ruff", "mypy", "pytest", "pytest-xdist", "schemathesis", "uv"):
        assert tool in pinned and "==" in pinned[tool], f"{tool} must be pinned exactly: {pinned.get(tool)}"


def test_the_lock_holds_what_the_editable_install_builds_with():
    """The README installs with `--no-build-isolation`, so the build backend and whatever it asks for an
    editable build (hatchling asks for `editables`) must come from the lock, or a fresh venv cannot build."""
    from packaging.requirements import Requirement

    pins = {}
    for line in (REPO / "requirements.lock").read_text().splitlines():
        if "==" in line and not line.startswith((" ", "#")):
            name, version = line.split()[0].split("==")
            pins[name.lower()] = version
    system = tomllib.loads((REPO / "pyproject.toml").read_text())["build-system"]
    backend = importlib.import_module(system["build-backend"])
    cwd = os.getcwd()
    try:
        os.chdir(REPO)
        wanted = [*system["requires"], *backend.get_requires_for_build_editable()]
    finally:
        os.chdir(cwd)
    for text in wanted:
        req = Requirement(text)
        assert req.name.lower() in pins, f"{req.name} is needed to build the editable install but not in the lock"
        assert req.specifier.contains(pins[req.name.lower()]), f"the lock's {req.name} {pins[req.name.lower()]} ∉ {req}"
