"""The Monte-Carlo study (scripts/study.py, docs/study.md) and the README's readings of it:
the documents are the script's, every study the README cites exists, and the table shows
what the statistics say (issue 16: "each README study claim cites the command that produces
its evidence")."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'scripts'))

import study  # noqa: E402


def test_each_studys_document_holds_the_command_the_script_runs() -> None:
    for s in study.STUDIES:
        doc = ROOT / 'docs' / 'study' / f'{s.id}.md'
        assert doc.exists(), f'{doc} missing: run python scripts/study.py --only {s.id}'
        text = doc.read_text(encoding='utf-8')
        assert f'    {s.command(study.SAMPLES)}\n' in text, f'{doc} is stale'
        assert (ROOT / 'docs' / 'study' / f'{s.id}.csv').exists()
    whole = (ROOT / 'docs' / 'study.md').read_text(encoding='utf-8')
    assert [m.group(1) for m in re.finditer(r'^### (\S+):', whole, re.M)] == [
        s.id for s in study.STUDIES]


def test_every_study_the_readme_cites_exists() -> None:
    readme = (ROOT / 'README.md').read_text(encoding='utf-8')
    section = readme[readme.index('**The study: statistics, not anecdotes.**'):]
    section = section[:section.index('\n## ')]
    cited = set(re.findall(r'`([a-z0-9-]+)`', section)) & {s.id for s in study.STUDIES}
    # every study is read in the README, and every backticked study id is one
    assert cited == {s.id for s in study.STUDIES}


def test_the_sweep_commands_are_valid_sweeps() -> None:
    from cartpend_ros.cli import build_parser

    parser = build_parser()
    for s in study.STUDIES:
        args = parser.parse_args(s.argv(study.SAMPLES, Path('/tmp/x')))
        assert args.command == 'sweep'


def test_the_table_shows_mean_interval_and_n_and_names_a_group_that_diverged(
        tmp_path: Path) -> None:
    csv = tmp_path / 's.csv'
    csv.write_text('ismc_controller.control,metric,n,mean,std,ci95_low,ci95_high\n'
                   'ismc,e_x_rms_settled,50,0.151,0.01,0.148,0.154\n'
                   'ismc,chattering,50,800.0,600.0,622.0,978.0\n'
                   'smc,e_x_rms_settled,0,nan,nan,nan,nan\n'
                   'smc,chattering,0,nan,nan,nan,nan\n')
    s = study.Study('t', 'title', 'config/paper.yaml', ('ismc_controller.control=[ismc, smc]',),
                    ('e_x_rms_settled', 'chattering'))
    lines = study.table(s, study.read_statistics(csv)).splitlines()
    assert lines[0] == '| control | n | e_x_rms_settled | chattering |'
    assert lines[2] == '| ismc | 50 | 0.151 [0.148, 0.154] | 800 [622, 978] |'
    assert lines[3].startswith('| smc | 0 | every run diverged |')


@pytest.mark.parametrize(('x', 'text'), [(0.0889, '0.0889'), (2.5e-05, '2.50e-05'),
                                         (31000.0, '3.10e+04'), (float('nan'), '—')])
def test_numbers_keep_three_digits(x: float, text: str) -> None:
    assert study.fmt(x) == text
