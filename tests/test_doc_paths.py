"""Every repository path the documentation names exists.

The documentation is ``README.md``, ``docs/**/*.md`` and ``projects/*/README.md``. Checked:

- repository paths in code (inline backticks, fenced and indented blocks): tokens starting with
  one of :data:`ROOTS`, relative to the repository root, e.g. ``mogde_plugin/analysis/overfit.py``
  or the config of a ``mim train`` command;
- markdown link targets (``[text](target)``), relative to the page's folder;
- commands ``python tools/....py`` / ``bash tools/....sh`` anywhere in the text.

A path may hold placeholders: ``<name>`` and ``*`` (any characters, at least one file must
match), ``{a,b}`` (every alternative must exist) and ``...`` (as ``*``). Paths in plain prose
are not checked: that is where a run report names what a file was called when it ran.
"""

from __future__ import annotations

import glob
import re
from pathlib import Path

import pytest

from mogde_plugin.utils.data_paths import repo_root

REPO = repo_root()
#: the folders a repository path in the documentation starts with
ROOTS = ('mogde_plugin/', 'configs/', 'projects/', 'tools/', 'docs/', 'tests/', 'demo/')
#: files a documented command writes that are not in the repository: path -> the command
OUTPUTS = {
    'docs/reports/gpu_check.json': 'tools/misc/gpu_check.sh',
    'docs/reports/gpu_check.md': 'tools/misc/gpu_check.sh',
}

_FENCE = re.compile(r'^(```|~~~).*?^\1[ \t]*$', re.M | re.S)
_INDENTED = re.compile(r'(?:^(?: {4}|\t).*\n?)+', re.M)
_INLINE = re.compile(r'(`+)(.+?)\1', re.S)
_LINK = re.compile(r'\]\(([^()\s]+)(?:\s+"[^"]*")?\)')
_TOKEN = re.compile(
    r'(?<![\w/.~$\-])((?:' + '|'.join(re.escape(r) for r in ROOTS) + r')[\w./<>*{},\-]*)'
)
_COMMAND = re.compile(r'\b(?:python3?|bash)\s+(tools/[\w./\-]+\.(?:py|sh))\b')


def doc_files(repo: Path = REPO) -> list[Path]:
    """The documentation pages: ``README.md``, ``docs/**/*.md``, ``projects/*/README.md``."""
    return [
        repo / 'README.md',
        *sorted((repo / 'docs').rglob('*.md')),
        *sorted((repo / 'projects').glob('*/README.md')),
    ]


def code_texts(text: str) -> list[str]:
    """The code of a markdown text: fenced blocks, indented blocks, inline backtick spans.

    Indented blocks are read outside fenced blocks and list items' continuation lines are not
    code: an indented block must follow a blank line (or start the text).
    """
    fenced = [m.group(0) for m in _FENCE.finditer(text)]
    rest = _FENCE.sub('\n', text)
    indented = [
        m.group(0)
        for m in _INDENTED.finditer(rest)
        if m.start() == 0 or rest[: m.start()].endswith('\n\n')
    ]
    rest = _INDENTED.sub(lambda m: '\n' if m.group(0) in indented else m.group(0), rest)
    inline = [m.group(2) for m in _INLINE.finditer(rest)]
    return fenced + indented + inline


def repo_paths(code: str) -> list[str]:
    """Repository paths in a piece of code: tokens starting with one of :data:`ROOTS` (not
    inside a longer path or a URL), trailing punctuation dropped."""
    return [m.group(1).rstrip('.,') for m in _TOKEN.finditer(code)]


def link_targets(text: str) -> list[str]:
    """Relative link targets of a markdown text, without their ``#anchor`` (URLs, mail and
    same-page anchors left out)."""
    out = []
    for m in _LINK.finditer(text):
        target = m.group(1).split('#', 1)[0]
        if target and not re.match(r'[a-z][a-z0-9+.\-]*:', target):
            out.append(target)
    return out


def tool_commands(text: str) -> list[str]:
    """The tools of ``python tools/....py`` and ``bash tools/....sh`` commands in a text."""
    return _COMMAND.findall(text)


def _alternatives(path: str) -> list[str]:
    """``{a,b}`` expanded (every combination), as glob patterns."""
    match = re.search(r'\{([^{}]*)\}', path)
    if match is None:
        pattern = re.sub(r'<[^<>]*>', '*', path).replace('...', '*')
        return [re.sub(r'\*+', '*', pattern)]
    head, tail = path[: match.start()], path[match.end() :]
    return [p for alt in match.group(1).split(',') for p in _alternatives(head + alt + tail)]


def missing(path: str, base: Path) -> list[str]:
    """The alternatives of ``path`` (:func:`_alternatives`) that match nothing under ``base``."""
    return [p for p in _alternatives(path) if not glob.glob(str(base / p))]


def problems(page: Path, repo: Path = REPO) -> list[str]:
    """Every documented path of ``page`` that does not exist, as ``'page: path'`` lines."""
    text = page.read_text()
    where = page.relative_to(repo)
    found = []
    for code in code_texts(text):
        for path in repo_paths(code):
            if path in OUTPUTS:
                continue
            found += [f'{where}: `{p}`' for p in missing(path, repo)]
    for target in link_targets(text):
        found += [f'{where}: link ({p})' for p in missing(target, page.parent)]
    for tool in tool_commands(text):
        if not (repo / tool).is_file():
            found.append(f'{where}: command tool {tool}')
    return sorted(set(found))


# ------------------------------------------------------------------ the checker itself
SAMPLE = """# A page

Run `python tools/misc/sweep.py CONFIG` on `projects/SMOKE/configs/{smoke,mogde-smoke}_x.py`
or [the guide](guide.md#setup), [a site](https://example.org/tools/none.py), [here](#top).
The old name tools/gone.py in prose is not checked.

    python tools/analysis_tools/absent.py --configs configs/_base_/*.py

```bash
mim test mmdet3d projects/<D>/configs/<B>.py --checkpoint work_dirs/x.pth
```
"""


def test_the_extractor_on_a_hand_made_page() -> None:
    codes = code_texts(SAMPLE)
    paths = [p for code in codes for p in repo_paths(code)]
    assert sorted(paths) == sorted(
        [
            'tools/misc/sweep.py',
            'projects/SMOKE/configs/{smoke,mogde-smoke}_x.py',
            'tools/analysis_tools/absent.py',
            'configs/_base_/*.py',
            'projects/<D>/configs/<B>.py',
        ]
    )
    assert link_targets(SAMPLE) == ['guide.md']
    assert tool_commands(SAMPLE) == ['tools/misc/sweep.py', 'tools/analysis_tools/absent.py']
    assert _alternatives('projects/SMOKE/configs/{smoke,mogde-smoke}_x.py') == [
        'projects/SMOKE/configs/smoke_x.py',
        'projects/SMOKE/configs/mogde-smoke_x.py',
    ]
    assert _alternatives('projects/<D>/configs/a_..._b.py') == ['projects/*/configs/a_*_b.py']


def test_a_planted_bad_path_is_caught(tmp_path: Path) -> None:
    """A page naming one existing and several missing paths in a tiny repository: exactly the
    missing ones are reported."""
    (tmp_path / 'tools' / 'misc').mkdir(parents=True)
    (tmp_path / 'tools' / 'misc' / 'sweep.py').write_text('')
    (tmp_path / 'configs' / '_base_').mkdir(parents=True)
    (tmp_path / 'configs' / '_base_' / 'a.py').write_text('')
    (tmp_path / 'projects' / 'SMOKE' / 'configs').mkdir(parents=True)
    (tmp_path / 'projects' / 'SMOKE' / 'configs' / 'smoke_x.py').write_text('')
    (tmp_path / 'projects' / 'SMOKE' / 'configs' / 'B.py').write_text('')
    (tmp_path / 'docs').mkdir()
    page = tmp_path / 'docs' / 'page.md'
    page.write_text(SAMPLE)
    assert problems(page, tmp_path) == [
        'docs/page.md: `projects/SMOKE/configs/mogde-smoke_x.py`',
        'docs/page.md: `tools/analysis_tools/absent.py`',
        'docs/page.md: command tool tools/analysis_tools/absent.py',
        'docs/page.md: link (guide.md)',
    ]
    (tmp_path / 'docs' / 'guide.md').write_text('')
    (tmp_path / 'projects' / 'SMOKE' / 'configs' / 'mogde-smoke_x.py').write_text('')
    (tmp_path / 'tools' / 'analysis_tools').mkdir()
    (tmp_path / 'tools' / 'analysis_tools' / 'absent.py').write_text('')
    assert problems(page, tmp_path) == []


def test_the_outputs_are_written_by_existing_tools() -> None:
    for path, tool in OUTPUTS.items():
        assert (REPO / tool).is_file(), f'{path}: its tool {tool} does not exist'
        assert not (REPO / path).exists() or path.startswith('docs/reports/'), path


# ------------------------------------------------------------------ the documentation
@pytest.mark.parametrize('page', doc_files(), ids=lambda p: str(p.relative_to(REPO)))
def test_every_documented_path_exists(page: Path) -> None:
    assert problems(page) == []
