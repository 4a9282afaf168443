"""ONNX export of a MoGDE detector at a fixed input size, with the intrinsics as an input.

The exported graph is the network only: normalised image ``(B, 3, H, W)`` and the projection of
that input image ``cam2img`` ``(B, 3, 4)`` (the pipeline's ``input_cam2img``) in; the raw head
outputs out. Decoding stays in Python (:func:`predict_from_raw`), as mmdeploy does for SMOKE.

Inside the graph: backbone -> neck -> GDE (pose head on the features and ``cam2img``, ground
depth map) -> GDF -> head. The GDE path is
:meth:`~mogde_plugin.models.necks.gde.MoGDEGroundDepthEstimator.ground_from_features`
(``pose_source`` 'predicted' or 'nominal', ``height_source`` 'fixed' or 'predicted'; the 'gt'
sources need labels and cannot be deployed). The head's part (its output names, the forward
to its raw outputs and their decoding) comes from its core's folder
(:func:`mogde_plugin.models.cores.export.onnx_core`): the SMOKE, GUPNet, M3D-RPN and MonoPair
cores have one.

Deformable convolutions: mmcv's DCNv2 (``ModulatedDeformConv2dPack``, what ``DLANeck`` builds
with ``use_dcn=True``) exports as mmcv's custom operator, which onnxruntime does not have.
:func:`export_onnx` (``pure_dcn=True``, the default) therefore exports a copy of the detector
in which every DCNv2 is a :class:`~mogde_plugin.models.layers.deform_conv.MoGDEDCNv2` with the
same parameters: bilinear sampling by index gathers, standard ONNX operators only.

Operators that the TorchScript exporter lacks are given symbolics by
:func:`register_onnx_symbolics`: ``aten::hypot``, ``aten::rad2deg``, ``aten::logaddexp``
(GUPNet's depth uncertainty), ``aten::linalg_solve`` (the geometry solves 3x3 systems: the
closed-form inverse through cross products where the exporter knows the size; any other size,
e.g. MonoPair's ``3K x 3K`` pair adjustment per image, Gauss-Jordan elimination with partial
pivoting in an ONNX ``Loop`` over the columns) and ``aten::triu_indices`` (MonoPair's pair
slots). Replaced, because the exporter's own are wrong for these models: ``aten::floor_divide``
(it truncates towards zero, the old torch semantics: the window attention's block count
``-(-H // b)`` would be 0), ``aten::index_add`` (it drops repeated indices, which
MonoPair's normal equations add up; now ``ScatterElements`` with ``reduction='add'``),
``aten::eye`` (onnxruntime has no boolean ``EyeLike``: a float identity, cast) and
``aten::atan2`` (onnxruntime's ``Atan`` is float32 only: a float64 atan2 takes its arctangent
in float32). The pose head's pre-pooling factor is chosen from f_y at trace time
(``pre_pool='auto'``) and is a constant of the graph: intrinsics with a very different f_y need
a new export.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from mogde_plugin.models.cores.export import onnx_core
from mogde_plugin.models.layers.deform_conv import use_pure_dcn
from mogde_plugin.utils.atomic_output import atomic_output

__all__ = [
    'MoGDEOnnxWrapper',
    'export_onnx',
    'max_abs_differences',
    'onnx_output_names',
    'predict_from_raw',
    'register_onnx_symbolics',
    'run_onnxruntime',
]

#: ONNX opset of the export (``GridSample`` needs >= 16).
DEFAULT_OPSET = 17
GDE_OUTPUTS = ('ground_depth', 'pitch', 'roll')


def onnx_output_names(detector: nn.Module) -> list[str]:
    """Names of the exported outputs, in order, for ``detector``.

    Args:
        detector: a ``MoGDEMono3D`` (or a plain single-stage mono3D detector, then without the
            GDE outputs) with a head that has an ONNX core (SMOKE, GUPNet, M3D-RPN,
            MonoPair).

    Returns:
        the head's outputs (its core's ``output_names``), then ``ground_depth``, ``pitch``,
        ``roll`` (degrees) when the detector has a GDE.
    """
    head = list(onnx_core(detector.bbox_head).output_names)
    return head + (list(GDE_OUTPUTS) if getattr(detector, 'gde', None) is not None else [])


class MoGDEOnnxWrapper(nn.Module):
    """The exportable network of a MoGDE detector: ``(img, cam2img) -> raw outputs``.

    Args:
        detector: a built ``MoGDEMono3D`` (or baseline) whose head has an ONNX core, in eval
            mode. Its modules are shared, not copied.

    ``forward(img (B, 3, H, W) normalised, cam2img (B, 3, 4))`` returns the tuple named by
    :func:`onnx_output_names`.
    """

    def __init__(self, detector: nn.Module) -> None:
        super().__init__()
        self.detector = detector
        self.core = onnx_core(detector.bbox_head)
        gde = getattr(detector, 'gde', None)
        if gde is not None and (gde.pose_source == 'gt' or gde.height_source == 'gt'):
            raise ValueError(
                "ONNX export: the GDE's pose_source/height_source 'gt' reads ground-truth labels; "
                "export a model with 'predicted' or 'nominal' pose and 'fixed' or 'predicted' "
                'height'
            )

    def state_dict(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        """The module's state without the non-tensor extra states of its modules (e.g. a
        head's flags): TorchScript tracing detaches every value of the state dict, and the flags
        are constants of the traced graph."""
        state = super().state_dict(*args, **kwargs)
        for key in [k for k, v in state.items() if not isinstance(v, Tensor)]:
            del state[key]
        return state

    def ground(self, feats: Tensor, K: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The GDE's ground depth map and pose from features and input intrinsics.

        Args:
            feats: ``(B, C, h, w)`` features at the GDE's stride.
            K: ``(B, 3, 3)`` intrinsics of the input image.

        Returns:
            (ground_depth ``(B, 1, h, w)``, pitch ``(B,)`` degrees, roll ``(B,)`` degrees).
        """
        out = self.detector.gde.ground_from_features(feats, K)
        return out['ground_depth'], out['pitch'], out['roll']

    def forward(self, img: Tensor, cam2img: Tensor) -> tuple[Tensor, ...]:
        """``img (B, 3, H, W)``, ``cam2img (B, 3, 4)`` -> raw outputs (see the class doc)."""
        det = self.detector
        feats = list(det.extract_feat({'imgs': img}))
        extra: tuple[Tensor, ...] = ()
        if getattr(det, 'gde', None) is not None:
            level = det.fusion_level
            depth, pitch, roll = self.ground(feats[level], cam2img[:, :, :3])
            if det.fusion is not None:
                feats[level] = det.fusion(feats[level], depth)
            extra = (depth, pitch, roll)
        return self.core.forward(tuple(feats), cam2img) + extra


# ---------------------------------------------------------------------------------- symbolics

#: TensorProto type of each scalar type name of the exporter's values
_ONNX_TYPES = {'Bool': 9, 'Long': 7, 'Int': 6, 'Float': 1, 'Double': 11, 'Half': 10}
#: torch ScalarType number (uint8, int8, int16, int32, int64, half, float, double, bool) ->
#: TensorProto type
_SCALAR_TO_ONNX = {0: 2, 1: 3, 2: 5, 3: 6, 4: 7, 5: 10, 6: 1, 7: 11, 11: 9}


def _hypot_symbolic(g: Any, a: Any, b: Any) -> Any:
    return g.op('Sqrt', g.op('Add', g.op('Mul', a, a), g.op('Mul', b, b)))


def _rad2deg_symbolic(g: Any, x: Any) -> Any:
    return g.op('Mul', x, g.op('Constant', value_t=torch.tensor(180.0 / math.pi)))


def _logaddexp_symbolic(g: Any, a: Any, b: Any) -> Any:
    # log(e^a + e^b) = max(a, b) + softplus(-|a - b|), stable for large |a - b|
    gap = g.op('Neg', g.op('Abs', g.op('Sub', a, b)))
    return g.op('Add', g.op('Max', a, b), g.op('Softplus', gap))


def _triu_indices_symbolic(g: Any, row: Any, col: Any, offset: Any, *args: Any) -> Any:
    # (2, Q) row-major (i, j) with j - i >= offset: NonZero of that mask (row-major, as torch)
    from torch.onnx import symbolic_helper

    def scalar(v: Any) -> Any:
        if symbolic_helper._is_value(v):
            return g.op(
                'Cast',
                g.op('Reshape', v, g.op('Constant', value_t=torch.tensor([]).long())),
                to_i=_ONNX_TYPES['Long'],
            )
        return g.op('Constant', value_t=torch.tensor(int(v)))

    zero, one = (g.op('Constant', value_t=torch.tensor(v)) for v in (0, 1))
    i = g.op('Range', zero, scalar(row), one)
    j = g.op('Range', zero, scalar(col), one)
    axis = [g.op('Constant', value_t=torch.tensor([a])) for a in (1, 0)]
    diff = g.op('Sub', g.op('Unsqueeze', j, axis[1]), g.op('Unsqueeze', i, axis[0]))
    off = symbolic_helper._maybe_get_const(offset, 'i')
    return g.op(
        'NonZero', g.op('GreaterOrEqual', diff, g.op('Constant', value_t=torch.tensor(off)))
    )


def _atan2_symbolic(g: Any, y: Any, x: Any) -> Any:
    # the exporter's own quadrant rule; onnxruntime's Atan is float32 only, so a float64
    # atan2 takes its arctangent in float32 (MonoPair's pair azimuths)
    slope = g.op('Div', y, x)
    if _float_kind(y, 'atan2') == 'Double':
        atan = g.op('Atan', g.op('Cast', slope, to_i=_ONNX_TYPES['Float']))
        atan = g.op('Cast', atan, to_i=_ONNX_TYPES['Double'])
    else:
        atan = g.op('Atan', slope)
    zero = g.op('CastLike', g.op('Constant', value_t=torch.tensor(0.0)), y)
    pi = g.op('CastLike', g.op('Constant', value_t=torch.tensor(math.pi)), y)
    upper = g.op('Where', g.op('Greater', y, zero), g.op('Add', atan, pi), g.op('Sub', atan, pi))
    return g.op('Where', g.op('Less', x, zero), upper, atan)


def _index_add_symbolic(
    g: Any, x: Any, dim: Any, index: Any, source: Any, alpha: Any = None
) -> Any:
    # the exporter's own silently drops repeated indices (MonoPair's normal equations add many
    # terms into one block): ScatterElements with reduction 'add' accumulates them
    from torch.onnx import symbolic_helper

    rank = symbolic_helper._get_tensor_rank(source)
    axis = symbolic_helper._maybe_get_const(dim, 'i')
    if rank is None or not isinstance(axis, int):
        raise NotImplementedError('ONNX export: index_add needs a known rank and a constant dim')
    axis %= rank
    if alpha is not None and symbolic_helper._maybe_get_const(alpha, 'f') not in (1, 1.0, None):
        source = g.op('Mul', source, g.op('CastLike', alpha, source))
    shape = [1] * rank
    shape[axis] = -1
    index = g.op('Reshape', index, g.op('Constant', value_t=torch.tensor(shape)))
    index = g.op('Expand', index, g.op('Shape', source))
    return g.op('ScatterElements', x, index, source, axis_i=axis, reduction_s='add')


def _eye_symbolic(g: Any, *args: Any) -> Any:
    # the exporter's own EyeLike keeps the requested type, and onnxruntime has no bool EyeLike
    # (MonoPair's pair rule builds a bool identity): the float identity, cast
    from torch.onnx import symbolic_helper

    if len(args) not in (5, 6):
        raise NotImplementedError(f'ONNX export: aten::eye with {len(args)} arguments')
    sizes, dtype = (args[:1] * 2, args[1]) if len(args) == 5 else (args[:2], args[2])
    shape = g.op(
        'Concat',
        *[
            g.op(
                'Reshape',
                g.op('Cast', v, to_i=_ONNX_TYPES['Long']),
                g.op('Constant', value_t=torch.tensor([1])),
            )
            for v in sizes
        ],
        axis_i=0,
    )
    zeros = g.op('ConstantOfShape', shape, value_t=torch.tensor([0.0]))
    scalar = symbolic_helper._maybe_get_const(dtype, 'i')
    to = _SCALAR_TO_ONNX.get(scalar if isinstance(scalar, int) else 6)
    if to is None:
        raise NotImplementedError(f'ONNX export: aten::eye of scalar type {scalar}')
    return g.op('Cast', g.op('EyeLike', zeros), to_i=to)


def _floor_divide_symbolic(g: Any, a: Any, b: Any) -> Any:
    # the exporter's own floor_divide truncates (old torch semantics): -6 // 8 gave 0, not -1
    from torch.onnx import TensorProtoDataType

    double = TensorProtoDataType.DOUBLE
    q = g.op('Floor', g.op('Div', g.op('Cast', a, to_i=double), g.op('Cast', b, to_i=double)))
    kind = a.type().scalarType() if a.type().kind() == 'TensorType' else None
    if kind in _ONNX_TYPES:
        return g.op('Cast', q, to_i=_ONNX_TYPES[kind])
    return g.op('CastLike', q, a)


def _solve_symbolic(g: Any, A: Any, B: Any, left: Any) -> Any:
    """``linalg_solve(A, B)`` for a square ``A (..., n, n)``: the closed-form inverse when ``n``
    is 3 at export, else Gauss-Jordan elimination with partial pivoting (an ONNX ``Loop`` over
    the ``n`` columns). ``B`` is ``(..., n)`` (a vector per matrix) or ``(..., n, k)``, with
    the batch shape of ``A``."""
    from torch.onnx import symbolic_helper

    if not symbolic_helper._maybe_get_const(left, 'b'):
        raise NotImplementedError('ONNX export: linalg_solve(left=False) is not supported')
    rank_a = symbolic_helper._get_tensor_rank(A)
    rank_b = symbolic_helper._get_tensor_rank(B)
    if rank_a is None or rank_b is None:
        raise NotImplementedError('ONNX export: linalg_solve needs inputs of a known rank')
    vector = rank_b == rank_a - 1
    if vector:
        B = g.op('Unsqueeze', B, g.op('Constant', value_t=torch.tensor([-1])))
    sizes = symbolic_helper._get_tensor_sizes(A)
    if sizes is not None and sizes[-1] == 3:
        X = _solve_3x3(g, A, B)
    else:
        X = _gauss_jordan(g, A, B, _float_kind(A, 'linalg_solve'))
    if vector:
        X = g.op('Squeeze', X, g.op('Constant', value_t=torch.tensor([-1])))
    return X


def _float_kind(x: Any, what: str) -> str:
    """The scalar type name ('Float', 'Double', 'Half') of ``x``, an input of ``what``."""
    kind = x.type().scalarType() if x.type().kind() == 'TensorType' else None
    if kind not in ('Float', 'Double', 'Half'):
        raise NotImplementedError(f'ONNX export: {what} of a {kind} tensor')
    return kind


def _solve_3x3(g: Any, A: Any, B: Any) -> Any:
    # A^-1 = [c1 x c2; c2 x c0; c0 x c1] / det(A) for the columns c_j of a 3x3 A.
    def const(values: Sequence[int]) -> Any:
        return g.op('Constant', value_t=torch.tensor(values, dtype=torch.long))

    def col(j: int) -> Any:
        return g.op('Gather', A, g.op('Constant', value_t=torch.tensor(j)), axis_i=-1)

    def cross(u: Any, v: Any) -> Any:
        i1, i2 = const([1, 2, 0]), const([2, 0, 1])
        a = g.op('Mul', g.op('Gather', u, i1, axis_i=-1), g.op('Gather', v, i2, axis_i=-1))
        b = g.op('Mul', g.op('Gather', u, i2, axis_i=-1), g.op('Gather', v, i1, axis_i=-1))
        return g.op('Sub', a, b)

    c0, c1, c2 = col(0), col(1), col(2)
    rows = [cross(c1, c2), cross(c2, c0), cross(c0, c1)]
    adj = g.op('Concat', *[g.op('Unsqueeze', r, const([-2])) for r in rows], axis_i=-2)
    det = g.op('ReduceSum', g.op('Mul', c0, rows[0]), const([-1]), keepdims_i=1)
    inv = g.op('Div', adj, g.op('Unsqueeze', det, const([-1])))
    return g.op('MatMul', inv, B)


def _gauss_jordan(g: Any, A: Any, B: Any, kind: str) -> Any:
    """``A^-1 B`` for ``A (..., n, n)``, ``B (..., n, k)`` of the float type ``kind``: for
    each column ``j`` (an ONNX ``Loop``), the row of the largest ``|a_ij|`` (``i >= j``, the
    first of equals, as LAPACK) is swapped into row ``j``, divided by its pivot and subtracted
    from every other row."""
    import dataclasses

    float_type = _ONNX_TYPES[kind]

    def const(ctx: Any, value: Any) -> Any:
        return ctx.op('Constant', value_t=torch.tensor(value))

    n = g.op('Gather', g.op('Shape', A), const(g, -1), axis_i=0)  # () int64
    index = g.op('Range', const(g, 0), n, const(g, 1))  # (n,)
    rows = g.op('Unsqueeze', index, const(g, [-1]))  # (n, 1)
    true = g.op('Cast', const(g, 1), to_i=_ONNX_TYPES['Bool'])
    loop = g.op('Loop', n, true, g.op('Concat', A, B, axis_i=-1))
    block = loop.node().addBlock()
    body = dataclasses.replace(g, block=block)
    j, _, Ab = (block.addInputToBlock() for _ in range(3))  # iteration, condition, [A | B]

    def op(name: str, *args: Any, **kw: Any) -> Any:
        return body.op(name, *args, **kw)

    j1 = op('Unsqueeze', j, const(body, [0]))  # (1,)
    below = op('Cast', op('GreaterOrEqual', index, j), to_i=float_type)  # rows i >= j
    col = op('Gather', Ab, j, axis_i=-1)  # (..., n)
    # |a_ij| on the rows i >= j, -1 above (never chosen)
    cand = op(
        'Add',
        op('Mul', op('Abs', col), below),
        op('Sub', below, op('CastLike', const(body, 1.0), below)),
    )
    p = op('ArgMax', cand, axis_i=-1, keepdims_i=1)  # (..., 1)
    is_p = op('Cast', op('Equal', rows, op('Unsqueeze', p, const(body, [-1]))), to_i=float_type)
    e_j = op('Cast', op('Equal', rows, j), to_i=float_type)  # (n, 1)
    row_p = op('ReduceSum', op('Mul', is_p, Ab), const(body, [-2]), keepdims_i=1)
    row_j = op('Gather', Ab, j1, axis_i=-2)  # (..., 1, n + k)
    Ab = op('Add', Ab, op('Mul', op('Sub', e_j, is_p), op('Sub', row_p, row_j)))
    pivot_row = op('Div', row_p, op('Gather', row_p, j1, axis_i=-1))
    Ab = op('Sub', Ab, op('Mul', op('Sub', op('Gather', Ab, j1, axis_i=-1), e_j), pivot_row))
    block.registerOutput(op('Identity', true))
    block.registerOutput(Ab)
    start = g.op('Unsqueeze', n, const(g, [0]))
    end = const(g, [torch.iinfo(torch.int64).max])
    return g.op('Slice', loop, start, end, const(g, [-1]))


def register_onnx_symbolics(opset: int = DEFAULT_OPSET) -> None:
    """ONNX symbolics (process-wide): ``aten::hypot``, ``rad2deg``, ``logaddexp``,
    ``linalg_solve`` (square systems), ``triu_indices``, and in place of the exporter's own a
    ``floor_divide`` that floors, an ``index_add`` that adds repeated indices up, an ``eye`` of
    any type and an ``atan2`` of float64 too (see the module docstring).

    Args:
        opset: the opset the symbolics are registered for (>= 15: ``CastLike``;
            ``Unsqueeze`` / ``ReduceSum`` take their axes as inputs).
    """
    if opset < 15:
        raise ValueError(f'register_onnx_symbolics: opset must be >= 15, got {opset}')
    torch.onnx.register_custom_op_symbolic('aten::hypot', _hypot_symbolic, opset)
    torch.onnx.register_custom_op_symbolic('aten::rad2deg', _rad2deg_symbolic, opset)
    torch.onnx.register_custom_op_symbolic('aten::floor_divide', _floor_divide_symbolic, opset)
    torch.onnx.register_custom_op_symbolic('aten::logaddexp', _logaddexp_symbolic, opset)
    torch.onnx.register_custom_op_symbolic('aten::linalg_solve', _solve_symbolic, opset)
    torch.onnx.register_custom_op_symbolic('aten::triu_indices', _triu_indices_symbolic, opset)
    torch.onnx.register_custom_op_symbolic('aten::eye', _eye_symbolic, opset)
    torch.onnx.register_custom_op_symbolic('aten::atan2', _atan2_symbolic, opset)
    torch.onnx.register_custom_op_symbolic('aten::index_add', _index_add_symbolic, opset)


def export_onnx(
    detector: nn.Module,
    out_file: str | Path,
    img: Tensor,
    cam2img: Tensor,
    opset: int = DEFAULT_OPSET,
    pure_dcn: bool = True,
) -> list[str]:
    """Export ``detector`` (eval mode) to ONNX at the size of ``img``.

    Args:
        detector: a built detector (see :class:`MoGDEOnnxWrapper`).
        out_file: the ``.onnx`` file to write.
        img: ``(B, 3, H, W)`` example input (normalised, as the data preprocessor gives it):
            fixes the batch and input size of the graph.
        cam2img: ``(B, 3, 4)`` (or ``(B, 3, 3)``) example projection of the input image; its
            f_y fixes the pose head's pre-pooling factor.
        opset: ONNX opset (>= 16 for ``GridSample``).
        pure_dcn: export mmcv's DCNv2 layers as
            :class:`~mogde_plugin.models.layers.deform_conv.MoGDEDCNv2` (standard operators;
            ``detector`` itself is left as it is). False keeps mmcv's custom operator
            ``mmcv::MMCVModulatedDeformConv2d``, for runtimes that have mmcv's operators only.

    Returns:
        the output names, in order.

    The graph is written under a temporary name beside ``out_file`` and moved onto it once the
    export has finished (:mod:`mogde_plugin.utils.atomic_output`): a failed export leaves no
    file, and an earlier ``out_file`` as it was.
    """
    if opset < 16:
        raise ValueError(f'export_onnx: the pose head needs opset >= 16 (GridSample), got {opset}')
    if img.ndim != 4 or img.shape[1] != 3:
        raise ValueError(f'export_onnx: img must be (B, 3, H, W), got {tuple(img.shape)}')
    cam2img = _as_projection(cam2img, img.shape[0])
    register_onnx_symbolics(opset)
    detector = detector.eval()
    if pure_dcn:
        detector = copy.deepcopy(detector)
        use_pure_dcn(detector)
    wrapper = MoGDEOnnxWrapper(detector).eval()
    names = onnx_output_names(detector)
    with torch.no_grad(), atomic_output(out_file) as tmp:
        torch.onnx.export(
            wrapper,
            (img, cam2img),
            str(tmp),
            dynamo=False,
            opset_version=opset,
            input_names=['img', 'cam2img'],
            output_names=names,
            do_constant_folding=True,
        )
    return names


def _as_projection(cam2img: Tensor, batch: int) -> Tensor:
    """``(B, 3, 3)`` / ``(B, 3, 4)`` / ``(B, 4, 4)`` -> float32 ``(B, 3, 4)``."""
    P = torch.as_tensor(cam2img, dtype=torch.float32)
    if P.ndim != 3 or P.shape[0] != batch or P.shape[1:] not in ((3, 3), (3, 4), (4, 4)):
        raise ValueError(
            f'cam2img must be ({batch}, 3, 3), ({batch}, 3, 4) or ({batch}, 4, 4), got '
            f'{tuple(P.shape)}'
        )
    P = P[:, :3]
    if P.shape[2] == 3:
        P = torch.cat([P, P.new_zeros(batch, 3, 1)], dim=2)
    return P.contiguous()


def run_onnxruntime(
    session_or_file: Any, img: Tensor | np.ndarray, cam2img: Tensor | np.ndarray
) -> list[np.ndarray]:
    """Run an exported model with onnxruntime on CPU.

    Args:
        session_or_file: an ``onnxruntime.InferenceSession`` or the ``.onnx`` path.
        img: ``(B, 3, H, W)`` at the exported size.
        cam2img: ``(B, 3, 3)`` / ``(B, 3, 4)`` / ``(B, 4, 4)``.

    Returns:
        the outputs, in the order of :func:`onnx_output_names`.
    """
    import onnxruntime as ort

    sess = session_or_file
    if not isinstance(sess, ort.InferenceSession):
        sess = ort.InferenceSession(str(sess), providers=['CPUExecutionProvider'])
    img_np = np.ascontiguousarray(np.asarray(img, dtype=np.float32))
    P = _as_projection(torch.as_tensor(np.asarray(cam2img)), img_np.shape[0]).numpy()
    return sess.run(None, {'img': img_np, 'cam2img': P})


def max_abs_differences(
    names: Sequence[str], ours: Sequence[Any], ref: Sequence[Any]
) -> dict[str, float]:
    """Largest absolute difference of each output against a reference.

    Args:
        names: output names.
        ours, ref: the outputs (tensors or arrays), same order and shapes.

    Returns:
        name -> ``max |ours - ref|`` (float64; integer outputs compared as numbers).
    """
    if not len(names) == len(ours) == len(ref):
        raise ValueError(f'{len(names)} names for {len(ours)} and {len(ref)} outputs')
    out = {}
    for name, a, b in zip(names, ours, ref):
        a = np.asarray(a.detach().cpu() if isinstance(a, Tensor) else a, dtype=np.float64)
        b = np.asarray(b.detach().cpu() if isinstance(b, Tensor) else b, dtype=np.float64)
        if a.shape != b.shape:
            raise ValueError(f'output {name!r}: shape {a.shape} against {b.shape}')
        out[name] = float(np.max(np.abs(a - b))) if a.size else 0.0
    return out


def predict_from_raw(
    detector: nn.Module, outputs: Sequence[Any], batch_img_metas: list[dict]
) -> list[Any]:
    """Decode the exported outputs into 3D boxes, in Python, with the detector's own code.

    Args:
        detector: the detector that was exported.
        outputs: the exported outputs (arrays or tensors), order of :func:`onnx_output_names`.
        batch_img_metas: the metainfo of each image, as the head's decoding reads it (SMOKE:
            ``cam2img``, ``trans_mat``; GUPNet: the network-input camera; M3D-RPN:
            ``img_shape`` and the network-input camera; all: ``box_type_3d``).

    Returns:
        per image an ``InstanceData`` with ``bboxes_3d``, ``scores_3d``, ``labels_3d``.
    """
    names = onnx_output_names(detector)
    t = {n: torch.as_tensor(np.asarray(o)) for n, o in zip(names, outputs)}
    return onnx_core(detector.bbox_head).decode(t, batch_img_metas)
