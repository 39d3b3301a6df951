"""The README's generated blocks match their sources, and its commands exist."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_readme_generated_blocks_are_up_to_date() -> None:
    proc = subprocess.run([sys.executable, str(REPO / 'scripts' / 'update_readme.py'), '--check'],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr


def test_readme_gives_the_two_commands_and_ci_runs_the_test_one() -> None:
    readme = (REPO / 'README.md').read_text()
    assert 'make run' in readme and 'make test' in readme
    assert 'make test' in (REPO / '.ci' / 'run').read_text()


def test_every_parameter_is_documented_in_the_readme() -> None:
    from cartpend_ros.experiment import parameter_table

    readme = (REPO / 'README.md').read_text()
    missing = [row['name'] for row in parameter_table() if f"`{row['name']}`" not in readme]
    assert not missing, missing
