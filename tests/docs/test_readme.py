"""What the README promises about the demo matches the demo itself."""

from __future__ import annotations

import re
import subprocess

from roar.cli import demo as cli_demo
from tests.conftest import REPO


def test_the_readme_and_the_demo_agree_on_how_long_it_takes():
    readme = re.search(r"`roar demo` \(about (\d+) s", (REPO / "README.md").read_text())
    demo = re.search(r"in about (\d+) s", cli_demo.__doc__ or "")
    assert readme and demo and readme.group(1) == demo.group(1)


def test_the_demos_default_output_folder_is_ignored_by_git():
    default = cli_demo.demo_command.__defaults__[0]  # the --out default
    ignored = subprocess.run(["git", "check-ignore", "-q", f"{default}/relation_matrix.png"], cwd=REPO)
    assert ignored.returncode == 0, f"{default}/ is not in .gitignore"
