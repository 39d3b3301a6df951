#!/usr/bin/env python3
"""Refresh the generated blocks of README.md from their sources (or check them).

    python scripts/update_readme.py [--check]

A block is the text between ``<!-- BEGIN name -->`` and ``<!-- END name -->``; its source:

- ``parameters``: the table of docs/parameters.md (itself generated from core/params.py);
- ``metrics``: the tables of docs/metrics.md;
- ``paper_study``: docs/paper_study.md (scripts/reproduce_paper.py);
- ``detection``: docs/detection.md (scripts/detection_study.py), when it exists;
- ``topics``: the topic table, from the graph's declaration (cartpend_ros/core/topology.py);
- ``bench``: bench/results.md (make bench), when it exists.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _after_first_table(text: str) -> str:
    """From the first table line of a generated doc to its end (drops its title and intro)."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith('|'):
            return '\n'.join(lines[i:]).strip() + '\n'
    return text


def _strip_title(text: str) -> str:
    lines = text.splitlines()
    if lines and lines[0].startswith('# '):
        lines = lines[1:]
    return '\n'.join(lines).strip() + '\n'


def sources() -> dict[str, str]:
    from cartpend_ros.core.topic_docs import topic_table

    out = {
        'topics': topic_table(),
        'parameters': _after_first_table((REPO / 'docs' / 'parameters.md').read_text()),
        'metrics': _strip_title((REPO / 'docs' / 'metrics.md').read_text()),
        'paper_study': _after_first_table((REPO / 'docs' / 'paper_study.md').read_text()),
    }
    detection = REPO / 'docs' / 'detection.md'
    if detection.exists():
        out['detection'] = _after_first_table(detection.read_text())
    bench = REPO / 'bench' / 'results.md'
    if bench.exists():
        out['bench'] = bench.read_text().strip() + '\n'
    return out


def render(readme: str) -> str:
    for name, body in sources().items():
        pattern = re.compile(rf'(<!-- BEGIN {name} -->\n).*?(<!-- END {name} -->)', re.S)
        readme = pattern.sub(lambda m, b=body: m.group(1) + b + m.group(2), readme)
    return readme


def main() -> int:
    path = REPO / 'README.md'
    old = path.read_text()
    new = render(old)
    if '--check' in sys.argv[1:]:
        if new != old:
            print('error: README.md is out of date: run python scripts/update_readme.py',
                  file=sys.stderr)
            return 1
        return 0
    path.write_text(new)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
