"""Every figure of the README's results is backed by a committed run report.

A figure here is a number with two or more decimals (``13.67``, ``0.085``) in the README's
"Results" section; it must appear, as the same digits, in some file under ``docs/reports/``.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPORTS = ROOT / 'docs' / 'reports'

#: a number with at least two decimals, not part of a longer token (a version, a path)
FIGURE = re.compile(r'(?<![\w.])\d+\.\d{2,}(?!\w|\.\w)')


def results_section(readme: str) -> str:
    """The README's text from ``## Results`` to the next level-2 heading."""
    start = readme.index('## Results')
    nxt = readme.find('\n## ', start + 1)
    return readme[start : nxt if nxt >= 0 else len(readme)]


def unbacked_figures(text: str, corpus: str) -> list[str]:
    """The figures of ``text`` that appear nowhere in ``corpus`` as a whole number token."""
    backed = set(FIGURE.findall(corpus))
    return sorted({f for f in FIGURE.findall(text) if f not in backed})


def report_corpus() -> str:
    """The text of every file under ``docs/reports/`` (markdown and JSON), joined."""
    return '\n'.join(
        p.read_text(encoding='utf-8', errors='ignore') for p in REPORTS.rglob('*') if p.is_file()
    )


def test_every_results_figure_is_in_a_report() -> None:
    section = results_section((ROOT / 'README.md').read_text(encoding='utf-8'))
    assert len(FIGURE.findall(section)) > 50  # the section holds the figures (not vacuous)
    missing = unbacked_figures(section, report_corpus())
    assert not missing, f'README figures without a report under docs/reports/: {missing}'


def test_a_planted_figure_is_caught() -> None:
    readme = (ROOT / 'README.md').read_text(encoding='utf-8')
    planted = readme.replace('## Results\n', '## Results\n\nA planted figure: 98.7654.\n', 1)
    assert unbacked_figures(results_section(planted), report_corpus()) == ['98.7654']


def test_the_figure_pattern_by_hand() -> None:
    text = 'AP 13.67 and 0.085. torch 2.13.0, 1.5x, v1.10 and file_0.25.json are not figures'
    assert FIGURE.findall(text) == ['13.67', '0.085']
    assert unbacked_figures('13.67 / 16.46', 'Car 16.46 | 113.67') == ['13.67']
