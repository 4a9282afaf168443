"""Every config loads, every model builds, and every +MoGDE config differs from its baseline
only in the MoGDE parts (same data, augmentation, schedule, seed, evaluation); so do the run
variants derived from a pair (overfit runs, pose-robustness tests)."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from mmengine.config import Config

from mogde_plugin.analysis.config_pairs import PAIR_MODEL_KEYS, PAIR_SHARED_KEYS
from mogde_plugin.analysis.config_variants import overfit_variant, perturbed_pose_variant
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


def assert_pair(path: Path, mogde: Config, base: Config) -> None:
    """``mogde`` (named by ``path``) differs from ``base`` only in the MoGDE parts."""
    for key in SHARED_KEYS:
        assert mogde.get(key) == base.get(key), f'{_rel(path)}: {key} differs from the baseline'
    strip = {k: v for k, v in mogde.model.items() if k not in MOGDE_MODEL_KEYS}
    base_strip = {k: v for k, v in base.model.items() if k not in MOGDE_MODEL_KEYS}
    assert strip == base_strip, f'{_rel(path)}: the model differs outside the MoGDE parts'
    assert mogde.model.type in MOGDE_DETECTORS and mogde.model.get('gde') is not None
    assert base.model.get('gde') is None and base.model.get('fusion') is None


@pytest.mark.parametrize('path', MOGDE_CONFIGS, ids=_rel)
def test_mogde_config_differs_from_its_baseline_only_in_mogde(path: Path, loaded) -> None:
    assert_pair(path, loaded[path], loaded[baseline_of(path)])


#: the pairs the run variants are derived from: the kitti-mini CPU twins (overfit runs) and the
#: full KITTI twins (pose-robustness tests)
OVERFIT_PAIRS = [p for p in MOGDE_CONFIGS if 'kitti-mini-cpu' in p.name]
ROBUSTNESS_PAIRS = [
    p for p in MOGDE_CONFIGS if 'kitti-mono3d' in p.name and p.parent.name == 'configs'
]


@pytest.mark.parametrize('path', OVERFIT_PAIRS, ids=_rel)
def test_overfit_variants_keep_the_pair(path: Path, loaded) -> None:
    variants = (overfit_variant(loaded[p]) for p in (path, baseline_of(path)))
    assert_pair(path, *variants)


@pytest.mark.parametrize('path', ROBUSTNESS_PAIRS, ids=_rel)
def test_pose_robustness_variants_keep_the_pair(path: Path, loaded) -> None:
    variants = (perturbed_pose_variant(loaded[p], 2.0) for p in (path, baseline_of(path)))
    assert_pair(path, *variants)


@pytest.mark.parametrize('path', BASELINES, ids=_rel)
def test_every_baseline_has_a_mogde_twin(path: Path) -> None:
    twins = [p for p in MOGDE_CONFIGS if baseline_of(p) == path]
    assert twins, f'{_rel(path)}: no mogde-... config pairs with this baseline'


@pytest.mark.parametrize('path', OVERFIT_PAIRS, ids=_rel)
def test_pair_check_detects_a_difference(path: Path, loaded) -> None:
    """The pair rule is not vacuous: :func:`assert_pair` fails on a twin with one augmentation
    removed from its training pipeline, and on a twin whose head differs, and passes on the
    pair itself."""
    mogde, base = loaded[path], loaded[baseline_of(path)]
    assert_pair(path, mogde, base)
    steps = mogde.train_dataloader.dataset.pipeline
    augment = [p for p in steps if p.type in mogde.ground_pose_augmentations]
    assert augment, f'{_rel(path)}: no augmenting step in the training pipeline'
    changed = copy.deepcopy(mogde)
    changed.train_dataloader.dataset.pipeline = [p for p in steps if p is not augment[0]]
    with pytest.raises(AssertionError, match='train_dataloader differs'):
        assert_pair(path, changed, base)
    changed = copy.deepcopy(mogde)
    changed.model.bbox_head.num_classes += 1
    with pytest.raises(AssertionError, match='the model differs outside the MoGDE parts'):
        assert_pair(path, changed, base)


@pytest.mark.parametrize('path', PROJECT_CONFIGS, ids=_rel)
def test_only_pose_aug_configs_train_with_camera_pose_augmentation(path: Path, loaded) -> None:
    """The paper's tables use each core's published recipe, without RandomCameraPose; only the
    ``_pose-aug`` configs (the robustness study's third arm) add it."""
    steps = [p['type'] for p in loaded[path].train_dataloader.dataset.pipeline]
    assert ('RandomCameraPose' in steps) == path.stem.endswith('_pose-aug'), _rel(path)


#: the +MoGDE configs of the projects' main folders: every variant except the ablations
MAIN_MOGDE_CONFIGS = [p for p in MOGDE_CONFIGS if p.parent.name == 'configs']


@pytest.mark.parametrize('path', MAIN_MOGDE_CONFIGS, ids=_rel)
def test_main_mogde_configs_test_with_the_predicted_pose(path: Path, loaded) -> None:
    """The paper's MoGDE tests with the pose its head predicts (the ablations change it)."""
    assert loaded[path].model.gde.pose_source == 'predicted', _rel(path)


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
