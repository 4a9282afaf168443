"""mogde-plugin: MoGDE ground depth estimation for mmdetection3d.

``import mogde_plugin`` (or ``custom_imports=dict(imports=['mogde_plugin'])`` in a config)
registers every module of the package in mmdet3d's registries.
"""

__version__ = '0.1.0'

from . import datasets, evaluation, models, structures, utils  # noqa: E402  (registration)

__all__ = ['__version__', 'datasets', 'evaluation', 'models', 'structures', 'utils']
