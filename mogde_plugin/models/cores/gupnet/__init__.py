"""The GUPNet-style core (configs in ``projects/GUPNet``): head, box code, hierarchical task
learning (weights and their training hook), GUPNet's object filter (a pipeline step) and the
ONNX part."""

from .coder import MoGDEGUPNetCoder, depth_bias_from_logit
from .export import GUPNetOnnxCore
from .head import GUPNET_TASKS, MoGDEGUPNetHead
from .hierarchical_task_learning import GUPNET_TASK_GRAPH, htl_weights, loss_drop
from .hierarchical_task_learning_hook import MoGDEHierarchicalTaskLearningHook
from .object_filter import MoGDEGUPNetObjectFilter, gupnet_unknown_level

__all__ = [
    'GUPNET_TASKS',
    'GUPNET_TASK_GRAPH',
    'GUPNetOnnxCore',
    'MoGDEGUPNetCoder',
    'MoGDEGUPNetHead',
    'MoGDEGUPNetObjectFilter',
    'MoGDEHierarchicalTaskLearningHook',
    'depth_bias_from_logit',
    'gupnet_unknown_level',
    'htl_weights',
    'loss_drop',
]
