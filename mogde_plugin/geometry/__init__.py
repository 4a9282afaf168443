"""Pure camera / ground geometry (torch, batched, differentiable). No mmdet3d imports."""
