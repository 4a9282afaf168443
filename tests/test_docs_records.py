"""Every figure of the reference pages ``docs/*.md`` is backed by a committed run report.

The rule of the README's results (``tests/test_readme_records.py``), for every page
``docs/*.md`` (the reference pages; the reports under ``docs/reports/`` are the records
themselves): a figure is a number with two or more decimals (``13.67``, ``0.085``), and it must
appear, as the same digits, in some file under ``docs/reports/``.

A figure that is not a measurement (a value worked by hand in a test) is exempt only through
:data:`ALLOWED`, one entry per page and figure with its reason.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from test_readme_records import FIGURE, ROOT, report_corpus, unbacked_figures

DOCS = ROOT / 'docs'
#: the reference pages: every markdown file of docs/ itself (not docs/reports/)
PAGES = sorted(DOCS.glob('*.md'))

#: (page name, figure) -> why the figure needs no run report
ALLOWED: dict[tuple[str, str], str] = {
    ('evaluation.md', '80.00'): (
        'worked by hand in tests/evaluation/test_kitti_eval.py: 45 cars, 9 moved out of IoU 0.7 '
        'and scored last, precision 1 up to recall 0.8: 32 of the 40 recall points'
    ),
    ('evaluation.md', '81.82'): (
        'worked by hand in tests/evaluation/test_kitti_eval.py: the same 45 cars, 9 of the 11 '
        'AP11 recall points'
    ),
    ('evaluation.md', '64.00'): (
        'worked by hand in tests/evaluation/test_kitti_eval.py: the 9 moved cars scored first, '
        'interpolated precision 0.8 at 32 of 40 points: 32 * 0.8 / 40'
    ),
    ('evaluation.md', '65.45'): (
        'worked by hand in tests/evaluation/test_kitti_eval.py: the same, AP11 = 9 * 0.8 / 11'
    ),
}


def page_figures_without_report(page: Path, corpus: str) -> list[str]:
    """The figures of ``page`` found in no report and not allowed for that page by name."""
    text = page.read_text(encoding='utf-8')
    return [f for f in unbacked_figures(text, corpus) if (page.name, f) not in ALLOWED]


@pytest.fixture(scope='module')
def corpus() -> str:
    return report_corpus()


def test_the_pages_are_found() -> None:
    names = {p.name for p in PAGES}
    assert {'evaluation.md', 'benchmarking.md', 'synthetic.md', 'robustness.md'} <= names
    assert not any(p.parent.name == 'reports' for p in PAGES)
    # the pages hold figures to check (the test is not vacuous)
    assert sum(len(FIGURE.findall(p.read_text(encoding='utf-8'))) for p in PAGES) > 150


@pytest.mark.parametrize('page', PAGES, ids=lambda p: p.name)
def test_every_page_figure_is_in_a_report(page: Path, corpus: str) -> None:
    missing = page_figures_without_report(page, corpus)
    assert not missing, f'docs/{page.name}: figures without a report under docs/reports/: {missing}'


def test_every_allowed_figure_is_still_needed(corpus: str) -> None:
    """An allow-list entry names a figure its page still shows and no report holds; a stale or
    unneeded entry fails here, so the list cannot grow into a blanket exemption."""
    for (name, figure), reason in ALLOWED.items():
        text = (DOCS / name).read_text(encoding='utf-8')
        assert figure in FIGURE.findall(text), f'docs/{name} no longer shows {figure}'
        assert unbacked_figures(figure, corpus) == [figure], f'{figure} is in a report now'
        assert reason.strip(), (name, figure)


def test_a_planted_figure_is_caught(tmp_path: Path, corpus: str) -> None:
    """A figure planted in a temporary copy of a page is reported; so is a figure that is
    allowed on another page only."""
    page = tmp_path / 'benchmarking.md'
    original = (DOCS / 'benchmarking.md').read_text(encoding='utf-8')
    page.write_text(original, encoding='utf-8')
    assert page_figures_without_report(page, corpus) == []
    planted = original.replace('## Results\n', '## Results\n\n| planted | 98.7654 |\n', 1)
    assert planted != original
    page.write_text(planted + '\nAn AP40 of 80.00 here.\n', encoding='utf-8')
    assert page_figures_without_report(page, corpus) == ['80.00', '98.7654']


def test_an_allowed_figure_is_allowed_on_its_page_only(tmp_path: Path, corpus: str) -> None:
    page = tmp_path / 'evaluation.md'
    page.write_text('AP40 80.00 and AP11 81.82, worked by hand; 12.3456 measured.\n')
    assert page_figures_without_report(page, corpus) == ['12.3456']
