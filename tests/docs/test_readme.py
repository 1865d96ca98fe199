"""The README's two commands are what CI runs, and what it says about the demo's output holds."""

from __future__ import annotations

import re
import subprocess

from roar.cli import demo as cli_demo
from tests.conftest import REPO


def _readme_commands() -> list[str]:
    blocks = re.findall(r"```sh\n(.*?)\n```", (REPO / "README.md").read_text(), flags=re.S)
    return [blocks[0].strip(), blocks[1].strip()]


def test_ci_installs_as_the_readmes_first_command_and_runs_its_second_exactly():
    install, tests = _readme_commands()
    assert install.endswith(" && roar demo")
    assert "--require-hashes -r requirements.lock" in install, "the first command must install from the lock"
    ci = [line.strip() for line in (REPO / ".ci" / "run").read_text().splitlines()]
    installs = [line for line in ci if line.startswith("python3 -m venv")]
    assert installs == [install.removesuffix(" && roar demo").replace("pip install ", "pip install -q ")]
    assert ci[-1] == tests, ".ci/run must end with exactly the README's test command"


def test_the_demos_default_output_folder_is_ignored_by_git():
    default = cli_demo.demo_command.__defaults__[0]  # the --out default
    ignored = subprocess.run(["git", "check-ignore", "-q", f"{default}/relation_matrix.png"], cwd=REPO)
    assert ignored.returncode == 0, f"{default}/ is not in .gitignore"
