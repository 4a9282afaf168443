"""What a baseline and its +MoGDE twin may differ in, and the check the comparison tools run.

A +MoGDE config is its baseline with the MoGDE parts added: the detector type, the ground depth
estimator (``gde``), the fusion (``fusion``, ``fusion_level``). Everything else a config fixes
(data pipelines and loaders, evaluators, schedule, optimiser, hooks, seed) and every other model
field must be equal, so that a comparison measures the MoGDE parts alone. The overfit, synthetic
and robustness tools refuse configs that break this (`config_pair_differences`,
`comparison_differences`), and ``tests/test_configs.py`` checks every project pair with the same
key lists.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from mogde_plugin.analysis.robustness import has_mogde

__all__ = [
    'PAIR_MODEL_KEYS',
    'PAIR_SHARED_KEYS',
    'comparison_differences',
    'config_pair_differences',
    'outside_mogde_differences',
]

#: everything a config fixes besides the model: a +MoGDE twin leaves all of it unchanged
PAIR_SHARED_KEYS = (
    'train_dataloader',
    'val_dataloader',
    'test_dataloader',
    'val_evaluator',
    'test_evaluator',
    'train_cfg',
    'val_cfg',
    'test_cfg',
    'optim_wrapper',
    'param_scheduler',
    'randomness',
    'default_hooks',
    'custom_hooks',
    'env_cfg',
    'auto_scale_lr',
    'load_from',
    'resume',
)
#: the only model fields MoGDE adds or changes
PAIR_MODEL_KEYS = ('type', 'gde', 'fusion', 'fusion_level')


def outside_mogde_differences(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    """The keys in which two configs differ outside the MoGDE parts (empty: none).

    Args:
        a, b: mmengine ``Config`` objects (or dicts of the same layout).

    Returns:
        ``'<key> differs'`` for each key of `PAIR_SHARED_KEYS` and ``'model.<key> differs'``
        for each model field outside `PAIR_MODEL_KEYS` whose values are not equal, in that order.
    """
    out = [f'{key} differs' for key in PAIR_SHARED_KEYS if a.get(key) != b.get(key)]
    model_a = {k: v for k, v in a['model'].items() if k not in PAIR_MODEL_KEYS}
    model_b = {k: v for k, v in b['model'].items() if k not in PAIR_MODEL_KEYS}
    for key in sorted(set(model_a) | set(model_b)):
        if model_a.get(key) != model_b.get(key):
            out.append(f'model.{key} differs')
    return out


def config_pair_differences(baseline: Mapping[str, Any], mogde: Mapping[str, Any]) -> list[str]:
    """Why two loaded configs are not a baseline and its +MoGDE twin (empty: they are).

    The twin must be a MoGDE detector (`has_mogde`) and the baseline not; apart from that they
    may differ only in the MoGDE parts (`outside_mogde_differences`).

    Returns:
        One line per difference, naming the key.
    """
    out = []
    if has_mogde(baseline['model']):
        out.append('the baseline is a MoGDE detector (it has a gde)')
    if not has_mogde(mogde['model']):
        out.append('the +MoGDE config is not a MoGDE detector (MoGDEMono3D with a gde)')
    return out + outside_mogde_differences(baseline, mogde)


def comparison_differences(configs: Sequence[Mapping[str, Any]], names: Sequence[str]) -> list[str]:
    """Why configs run side by side are not a fair comparison (empty: they are).

    Each config is compared with the first by `outside_mogde_differences`: any number of
    baselines and +MoGDE twins of one detector may be compared, nothing else.

    Args:
        configs: the loaded (or built) configs, in run order.
        names: a name for each, used in the lines.

    Returns:
        ``'<name>: <key> differs from <first name>'`` per difference.
    """
    if len(configs) != len(names):
        raise ValueError(f'{len(configs)} configs but {len(names)} names')
    return [
        f'{name}: {why} from {names[0]}'
        for cfg, name in zip(configs[1:], names[1:])
        for why in outside_mogde_differences(configs[0], cfg)
    ]
