"""Every config loads, every model builds, and every +MoGDE config differs from its baseline
only in the MoGDE parts (same data, augmentation, schedule, seed, evaluation)."""

from __future__ import annotations

from pathlib import Path

import pytest
from mmengine.config import Config

from mogde_plugin.analysis.synthetic_benchmark import PAIR_MODEL_KEYS, PAIR_SHARED_KEYS
from mogde_plugin.utils.data_paths import repo_root

ROOT = repo_root()
PROJECT_CONFIGS = sorted((ROOT / 'projects').glob('*/configs/**/*.py'))
MOGDE_PREFIX = 'mogde-'
# everything a config fixes besides the model (a +MoGDE twin must not change any of it), the
# only model fields MoGDE adds or changes, and the detectors that carry them
SHARED_KEYS = PAIR_SHARED_KEYS
MOGDE_MODEL_KEYS = PAIR_MODEL_KEYS
MOGDE_DETECTORS = ('MoGDEMono3D', 'MoGDERectifiedMono3D')


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def baseline_of(path: Path) -> Path:
    """The baseline twin of a +MoGDE config: the non-MoGDE config of the same project whose
    name is the longest prefix of this one's name without ``mogde-`` (same folder or a parent
    folder, so ablations pair with the full baseline)."""
    stem = path.stem[len(MOGDE_PREFIX) :]
    project = path.parents[0]
    while project.name != 'configs':
        project = project.parent
    candidates = [
        p
        for p in project.glob('**/*.py')
        if not p.name.startswith(MOGDE_PREFIX)
        and stem.startswith(p.stem)
        and path.parent.is_relative_to(p.parent)
    ]
    if not candidates:
        raise FileNotFoundError(f'{_rel(path)}: no baseline config whose name it extends')
    return max(candidates, key=lambda p: len(p.stem))


MOGDE_CONFIGS = [p for p in PROJECT_CONFIGS if p.name.startswith(MOGDE_PREFIX)]
BASELINES = [p for p in PROJECT_CONFIGS if not p.name.startswith(MOGDE_PREFIX)]


def test_configs_found() -> None:
    assert MOGDE_CONFIGS and BASELINES, 'no configs under projects/*/configs'


@pytest.fixture(scope='module')
def loaded() -> dict[Path, Config]:
    return {p: Config.fromfile(str(p)) for p in PROJECT_CONFIGS}


@pytest.mark.parametrize('path', MOGDE_CONFIGS, ids=_rel)
def test_mogde_config_differs_from_its_baseline_only_in_mogde(path: Path, loaded) -> None:
    mogde, base = loaded[path], loaded[baseline_of(path)]
    for key in SHARED_KEYS:
        assert mogde.get(key) == base.get(key), f'{_rel(path)}: {key} differs from the baseline'
    strip = {k: v for k, v in mogde.model.items() if k not in MOGDE_MODEL_KEYS}
    base_strip = {k: v for k, v in base.model.items() if k not in MOGDE_MODEL_KEYS}
    assert strip == base_strip, f'{_rel(path)}: the model differs outside the MoGDE parts'
    assert mogde.model.type in MOGDE_DETECTORS and mogde.model.get('gde') is not None
    assert base.model.get('gde') is None and base.model.get('fusion') is None


@pytest.mark.parametrize('path', BASELINES, ids=_rel)
def test_every_baseline_has_a_mogde_twin(path: Path) -> None:
    twins = [p for p in MOGDE_CONFIGS if baseline_of(p) == path]
    assert twins, f'{_rel(path)}: no mogde-... config pairs with this baseline'


def test_pair_check_detects_a_difference(loaded) -> None:
    """The pair rule is not vacuous: a twin with one augmentation removed fails it."""
    for path in (p for p in MOGDE_CONFIGS if 'kitti-mini-cpu' in p.name):
        mogde, base = loaded[path], loaded[baseline_of(path)]
        changed = mogde.copy()
        steps = changed.train_dataloader.dataset.pipeline
        augment = [p for p in steps if p.type == 'RandomCameraPose']
        assert augment, f'{_rel(path)}: no RandomCameraPose in the training pipeline'
        changed.train_dataloader.dataset.pipeline = [p for p in steps if p is not augment[0]]
        assert changed.train_dataloader != base.train_dataloader


def test_ablations_change_what_their_name_says(loaded) -> None:
    """Table 2 rows on each core: projection transform, conv fusion, nominal pose, oracle pose,
    no fusion."""
    for path in MOGDE_CONFIGS:
        if path.parent.name != 'ablations':
            continue
        model = loaded[path].model
        fusion = model.get('fusion')
        name = path.stem
        assert ('conv-fusion' in name) == (fusion is not None and fusion.type == 'MoGDEConvFusion')
        rectified = 'projection-transform' in name
        assert ('no-fusion' in name or rectified) == (fusion is None)
        assert rectified == (model.type == 'MoGDERectifiedMono3D')
        assert ('nominal-pose' in name) == (model.gde.pose_source == 'nominal')
        assert ('gt-pose' in name) == (model.gde.pose_source == 'gt')


@pytest.mark.parametrize('path', [p for p in PROJECT_CONFIGS if 'kitti-mini' in p.name], ids=_rel)
def test_cpu_configs_build(path: Path, loaded) -> None:
    """The CPU variants build their model (no DCN, no pretrained download)."""
    from mmdet3d.registry import MODELS
    from mmdet3d.utils import register_all_modules

    import mogde_plugin  # noqa: F401

    register_all_modules(init_default_scope=True)
    cfg = loaded[path]
    assert cfg.model.backbone.get('init_cfg') is None
    model = MODELS.build(cfg.model)
    assert sum(p.numel() for p in model.parameters()) > 1e6
