"""The package's layers: every module imports only from its own layer or the layers below.

Layers, bottom to top (read from the imports of every module, parsed with ``ast``, including
the imports inside functions):

0. ``geometry``, ``utils``: pure torch / numpy geometry, data paths and checkpoint helpers;
1. ``structures``: the per-image camera state and the labels that move with it;
2. ``datasets``, ``models``, ``evaluation``: the mmdet3d modules;
3. ``analysis``, ``deployment``, ``visualization``: tools built on all of the above (and the
   only places that may ``import mogde_plugin`` as a whole, to register everything).

And one rule across layer 2: models and evaluation read the camera state through
``structures``, never from the data transforms (``mogde_plugin.datasets.transforms``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'mogde_plugin'

LAYERS: dict[str, int] = {
    'geometry': 0,
    'utils': 0,
    'structures': 1,
    'datasets': 2,
    'models': 2,
    'evaluation': 2,
    'analysis': 3,
    'deployment': 3,
    'visualization': 3,
}
#: layer of ``import mogde_plugin`` (the whole package)
WHOLE_PACKAGE = 3

#: (importing subpackage, forbidden module prefix)
FORBIDDEN: tuple[tuple[str, str], ...] = (
    ('models', 'mogde_plugin.datasets.transforms'),
    ('evaluation', 'mogde_plugin.datasets.transforms'),
)


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob('*.py') if p.parent != PACKAGE)


def _imported(path: Path, package_dir: Path = PACKAGE) -> list[tuple[int, str]]:
    """``(line, absolute module name)`` of every ``mogde_plugin`` import of a module.

    ``from a.b import c`` gives ``a.b`` and ``a.b.c`` (c may be a module); relative imports
    are resolved from the module's place under ``package_dir``.
    """
    rel = path.relative_to(package_dir.parent).with_suffix('')
    package = list(rel.parts[:-1])  # the package a relative import starts from
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                if node.module:
                    out.append((node.lineno, '.'.join(base + [node.module])))
                else:  # from . import x: x may be a module
                    out += [(node.lineno, '.'.join(base + [a.name])) for a in node.names]
            else:
                out.append((node.lineno, node.module))
                out += [(node.lineno, f'{node.module}.{a.name}') for a in node.names]
    return [(line, name) for line, name in out if name.split('.')[0] == 'mogde_plugin']


def test_every_subpackage_has_a_layer():
    subpackages = {p.name for p in PACKAGE.iterdir() if (p / '__init__.py').is_file()}
    assert subpackages == set(LAYERS), (
        'place every subpackage of mogde_plugin in LAYERS of tests/test_layering.py: '
        f'unknown {sorted(subpackages - set(LAYERS))}, gone {sorted(set(LAYERS) - subpackages)}'
    )


def test_the_parser_sees_relative_and_function_level_imports(tmp_path):
    """The import reader on a hand-written module (an independent check of the checker)."""
    source = (
        'from ..detectors import x\n'
        'from . import gde\n'
        'def f():\n'
        '    import mogde_plugin\n'
        '    from mogde_plugin.datasets.transforms.camera_state import CAMERA_KEYS\n'
    )
    path = tmp_path / 'mogde_plugin' / 'models' / 'necks' / 'example.py'
    path.parent.mkdir(parents=True)
    path.write_text(source)
    names = {name for _, name in _imported(path, tmp_path / 'mogde_plugin')}
    assert names == {
        'mogde_plugin',
        'mogde_plugin.models.detectors',
        'mogde_plugin.models.necks.gde',
        'mogde_plugin.datasets.transforms.camera_state',
        'mogde_plugin.datasets.transforms.camera_state.CAMERA_KEYS',
    }


@pytest.mark.parametrize('path', _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_follow_the_layers(path: Path):
    own = path.relative_to(PACKAGE).parts[0]
    assert own in LAYERS, f'{own} has no layer (see test_every_subpackage_has_a_layer)'
    wrong = []
    for line, name in _imported(path):
        parts = name.split('.')
        target = parts[1] if len(parts) > 1 else None
        if target is None:
            layer = WHOLE_PACKAGE
        elif target in LAYERS:
            layer = LAYERS[target]
        else:
            continue  # a top-level module such as mogde_plugin.__version__
        if target != own and layer > LAYERS[own]:
            wrong.append(f'line {line}: {name} (layer {layer} above {own}, layer {LAYERS[own]})')
        for importer, prefix in FORBIDDEN:
            if own == importer and (name == prefix or name.startswith(prefix + '.')):
                wrong.append(f'line {line}: {name} ({importer} must use mogde_plugin.structures)')
    assert not wrong, f'{path.relative_to(PACKAGE.parent)}:\n' + '\n'.join(wrong)
