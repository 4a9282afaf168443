"""`custom_imports=dict(imports=['mogde_plugin'])` registers the package's modules in mmdet3d."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REGISTRIES = ('MODELS', 'TASK_UTILS', 'HOOKS', 'TRANSFORMS')


def _core_registrations() -> dict[str, list[str]]:
    """The registered classes that the detection cores export (each core package's
    ``__all__``, every package under ``mogde_plugin/models/cores``), by registry."""
    import mmdet3d.registry

    import mogde_plugin.models.cores as cores

    found: dict[str, list[str]] = {name: [] for name in REGISTRIES}
    packages = [m.name for m in pkgutil.iter_modules(cores.__path__) if m.ispkg]
    assert packages, 'no core package under mogde_plugin/models/cores'
    for package in packages:
        module = importlib.import_module(f'{cores.__name__}.{package}')
        for name in module.__all__:
            for registry in REGISTRIES:
                if getattr(mmdet3d.registry, registry).module_dict.get(name) is getattr(
                    module, name
                ):
                    found[registry].append(name)
    return found


CORES = _core_registrations()
# the derivation must find the three heads (an empty list would check nothing)
assert {'MoGDEGUPNetHead', 'MoGDEM3DRPNHead', 'MoGDEMonoPairHead'} <= set(CORES['MODELS']), CORES

EXPECTED = {
    'MODELS': [
        'MoGDEMono3D',
        'MoGDEGroundDepthEstimator',
        'MoGDECameraPoseHead',
        'MoGDEGroundAwareFusion',
        'MoGDEConvFusion',
        'MoGDEPoseLoss',
        'MoGDERectifiedMono3D',
        'MoGDELaplacianAleatoricLoss',
        'MoGDEDenseNet121',
        *CORES['MODELS'],
    ],
    'TASK_UTILS': CORES['TASK_UTILS'],
    'HOOKS': ['MoGDEGroundPoseHook', 'MoGDEProvenanceHook', *CORES['HOOKS']],
    'TRANSFORMS': [
        'LoadGroundPose',
        'RandomCameraPose',
        'MoGDEAffineResize',
        'MoGDERandomFlip3D',
        'MoGDEResize3D',
        'MoGDERandomResize3D',
        'MoGDEPack3DDetInputs',
        'LoadStockGroundPose',
        'ShuffledGroundPose',
        'RandomCropScale',
        *CORES['TRANSFORMS'],
    ],
    'METRICS': ['MoGDEKittiMetric', 'MoGDEDistanceKittiMetric'],
}


def test_custom_imports_registers_everything(tmp_path: Path) -> None:
    """In a fresh interpreter, a plain mmdet3d config with custom_imports sees the modules."""
    cfg = tmp_path / 'user_config.py'
    cfg.write_text(
        "_base_ = ['mmdet3d::smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py']\n"
        "custom_imports = dict(imports=['mogde_plugin'], allow_failed_imports=False)\n"
        "model = dict(type='MoGDEMono3D', backbone=dict(init_cfg=None),\n"
        "             gde=dict(type='MoGDEGroundDepthEstimator'),\n"
        "             fusion=dict(type='MoGDEGroundAwareFusion', in_channels=64))\n"
    )
    code = textwrap.dedent(
        f"""
        import sys
        assert 'mogde_plugin' not in sys.modules
        from mmengine import Config
        from mmengine.registry import init_default_scope
        from mmdet3d.registry import HOOKS, METRICS, MODELS, TASK_UTILS, TRANSFORMS
        cfg = Config.fromfile({str(cfg)!r})
        assert 'mogde_plugin' in sys.modules
        init_default_scope('mmdet3d')
        expected = {EXPECTED!r}
        registries = dict(MODELS=MODELS, TRANSFORMS=TRANSFORMS, METRICS=METRICS,
                          TASK_UTILS=TASK_UTILS, HOOKS=HOOKS)
        missing = [n for r, names in expected.items() for n in names
                   if registries[r].get(n) is None]
        assert not missing, missing
        model = MODELS.build(cfg.model)
        print(type(model).__name__, type(model.gde).__name__, type(model.fusion).__name__)
        """
    )
    res = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr[-4000:]
    assert 'MoGDEMono3D MoGDEGroundDepthEstimator MoGDEGroundAwareFusion' in res.stdout


#: every shipped config: the detector projects' (projects/<Detector>/configs) and any under
#: configs/, without the fragments of configs/_base_
CONFIGS = sorted(
    p.relative_to(ROOT)
    for pattern in ('configs/**/*.py', 'projects/*/configs/**/*.py')
    for p in ROOT.glob(pattern)
    if '_base_' not in p.parts
)
if not CONFIGS:  # a parametrisation over nothing would pass silently
    raise FileNotFoundError(f'no config found under {ROOT}/configs or {ROOT}/projects/*/configs')


@pytest.mark.parametrize('config', CONFIGS, ids=str)
def test_every_config_builds(config: Path) -> None:
    """Every shipped config parses, uses the CPU-correct metric (or one built on it, e.g. the
    distance-binned one) and builds its model."""
    from mmdet3d.registry import MODELS
    from mmengine import Config
    from mmengine.registry import init_default_scope

    cfg = Config.fromfile(str(ROOT / config))
    init_default_scope('mmdet3d')
    from mmdet3d.registry import METRICS

    from mogde_plugin.evaluation import MoGDEKittiMetric

    for key in ('val_evaluator', 'test_evaluator'):
        if cfg.get(key) is not None:  # None: no such loop (e.g. no validation)
            metric = METRICS.get(cfg[key]['type'])
            assert metric is not None and issubclass(metric, MoGDEKittiMetric), (
                f'{config}: {key} is {cfg[key]["type"]}, not the CPU-correct MoGDEKittiMetric '
                '(or a subclass)'
            )
    cfg.model.backbone.init_cfg = None
    model = MODELS.build(cfg.model)
    assert sum(p.numel() for p in model.parameters()) > 1e6
