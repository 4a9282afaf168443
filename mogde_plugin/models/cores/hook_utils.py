"""What the cores' training hooks share: finding the head they drive in the runner's model."""

from __future__ import annotations

from mmengine.model import is_model_wrapper
from torch import nn

__all__ = ['runner_head', 'unwrapped_model']


def unwrapped_model(runner) -> nn.Module:
    """The runner's model, without a distributed / data-parallel wrapper."""
    return runner.model.module if is_model_wrapper(runner.model) else runner.model


def runner_head(runner, name: str, needs: str, who: str, what: str) -> nn.Module:
    """The detector's ``name`` attribute (its head), checked to have the attribute ``needs``.

    Args:
        runner: an mmengine runner.
        name: the head's attribute name on the detector (e.g. ``'bbox_head'``).
        needs: an attribute the head must have.
        who: the calling hook, for the error message.
        what: how the error describes a head without ``needs`` (e.g. ``'has no task_weights'``).

    Raises:
        AttributeError: no such head, or it lacks ``needs``.
    """
    head = getattr(unwrapped_model(runner), name, None)
    if head is None or not hasattr(head, needs):
        raise AttributeError(
            f'{who}: model.{name} is missing or {what} (got {type(head).__name__})'
        )
    return head
