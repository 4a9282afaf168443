"""The ONNX part of the detection cores: one :class:`OnnxCore` per exportable head class.

A core's folder defines a subclass, registered for its head with :func:`register_onnx_core`;
the export wrapper (:mod:`mogde_plugin.deployment.onnx_export`) finds it with
:func:`onnx_core` and knows nothing else about the core.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from mmengine.structures import InstanceData
from torch import Tensor, nn

__all__ = ['ONNX_CORES', 'OnnxCore', 'onnx_core', 'register_onnx_core']


class OnnxCore:
    """How one head is exported: its output names, its raw-output forward, its decoding.

    Args:
        head: the detector's built head (shared, not copied).
    """

    #: names of the head's exported outputs, in the order :meth:`forward` returns them
    output_names: tuple[str, ...] = ()

    def __init__(self, head: nn.Module) -> None:
        self.head = head

    def forward(self, feats: tuple[Tensor, ...], cam2img: Tensor) -> tuple[Tensor, ...]:
        """The raw outputs, static shapes only (the part of the graph after the neck).

        Args:
            feats: the neck's outputs (fused where the detector fuses), each ``(B, C, h, w)``.
            cam2img: ``(B, 3, 4)`` projection of each input image.

        Returns:
            one tensor per name of :attr:`output_names`.
        """
        raise NotImplementedError

    def decode(
        self, outputs: Mapping[str, Tensor], batch_img_metas: list[dict]
    ) -> list[InstanceData]:
        """The 3D boxes of each image from the raw outputs, with the head's own decoding.

        Args:
            outputs: name -> tensor, the names of :attr:`output_names`.
            batch_img_metas: the metainfo of each image.

        Returns:
            per image an ``InstanceData`` with ``bboxes_3d``, ``scores_3d``, ``labels_3d``.
        """
        raise NotImplementedError


#: head class -> the :class:`OnnxCore` that exports it
ONNX_CORES: dict[type[nn.Module], type[OnnxCore]] = {}


def register_onnx_core(
    head_type: type[nn.Module],
) -> Callable[[type[OnnxCore]], type[OnnxCore]]:
    """Class decorator: ``cls`` exports heads of exactly the class ``head_type``.

    Raises:
        KeyError: ``head_type`` has an ONNX core already.
    """

    def add(cls: type[OnnxCore]) -> type[OnnxCore]:
        if head_type in ONNX_CORES:
            raise KeyError(
                f'{head_type.__name__} has an ONNX core already: {ONNX_CORES[head_type].__name__}'
            )
        ONNX_CORES[head_type] = cls
        return cls

    return add


def onnx_core(head: nn.Module) -> OnnxCore:
    """The ONNX core of ``head``, built on it.

    Raises:
        NotImplementedError: no core exports heads of ``head``'s class.
    """
    cls = ONNX_CORES.get(type(head))
    if cls is None:
        names = sorted(t.__name__ for t in ONNX_CORES)
        raise NotImplementedError(
            f'ONNX export supports the heads {names}, not {type(head).__name__} '
            '(export its backbone, neck and dense outputs by hand)'
        )
    return cls(head)
