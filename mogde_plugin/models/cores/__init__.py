"""The detection cores: one package per core, each with everything only that core uses.

A core's package holds its head, its box coder, the layers, training hooks and pure geometry
that no other core needs (pure geometry as in :mod:`mogde_plugin.geometry`: torch functions,
no mmdet3d imports), and its ONNX part (:mod:`.export`: output names, raw-output forward,
decoding). What two or more cores share lives outside the core packages: the box-code formulas
and angles in :mod:`mogde_plugin.geometry` (``box3d_coding``, ``angles``), the CenterNet target
helpers in :mod:`.centernet_targets`, the losses in :mod:`mogde_plugin.models.losses`.

Adding a core: its package here, one import line below, its configs in ``projects/<Detector>/``.
"""

from . import (
    gupnet,  # noqa: F401
    m3drpn,  # noqa: F401
    monopair,  # noqa: F401
    smoke,  # noqa: F401
)
