"""Per-camera pose refinement: gsplat simple_trainer's 9-D delta (translation + 6-D rotation).

Each training view k has a learnable ``delta[k] = (dx [3], drot [6])``, zero at the start. As in
gsplat's ``CameraOptModule`` (examples/utils.py, not part of the installed package, hence our own
copy of the idea), the delta right-multiplies the camera-to-world pose:

    camtoworld' = camtoworld @ [[R6(identity6 + drot), dx], [0, 1]]

with R6 the Gram-Schmidt 6-D rotation of Zhou et al. 2019. We store camera_from_world, so
``viewmat' = T^-1 @ viewmat`` with ``T^-1 = [[R^T, -R^T dx], [0, 1]]``: dx is in the camera's own
frame. gsplat's trainer normalises the world to a unit-sized scene before this; we do not, so the
learnt translation is multiplied by ``translation_scale`` (the scene scale): a delta of 1e-3 moves
a camera by 0.1 % of the scene here as there. Adam, weight decay 1e-6 (gsplat's ``pose_opt_reg``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from asyncevgs.errors import check_shape

IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def rotation_6d_to_matrix(d6: Tensor) -> Tensor:
    """[..., 6] -> rotation matrices [..., 3, 3] (rows b1, b2, b3 from Gram-Schmidt, as pytorch3d)."""
    check_shape("d6", d6, ("...", 6))
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = F.normalize(a1, dim=-1)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-2)


class CameraOpt(nn.Module):
    """Learnable pose deltas [n, 9] for ``n`` cameras; ``forward(viewmats, ids)`` applies them."""

    def __init__(self, n: int, translation_scale: float = 1.0):
        super().__init__()
        self.translation_scale = float(translation_scale)
        self.embeds = nn.Embedding(n, 9)
        nn.init.zeros_(self.embeds.weight)
        self.register_buffer("identity", torch.tensor(IDENTITY_6D))

    def __len__(self) -> int:
        return int(self.embeds.num_embeddings)

    def forward(self, viewmats: Tensor, ids: Tensor) -> Tensor:
        """Refined camera_from_world [B, 4, 4] of viewmats [B, 4, 4] for cameras ``ids`` [B] (long)."""
        B = check_shape("viewmats", viewmats, ("B", 4, 4))["B"]
        check_shape("ids", ids, (B,))
        d = self.embeds(ids)  # [B, 9]
        R = rotation_6d_to_matrix(d[:, 3:] + self.identity)  # [B, 3, 3]
        inv = torch.zeros((B, 4, 4), dtype=viewmats.dtype, device=viewmats.device)
        Rt = R.transpose(1, 2).to(viewmats.dtype)
        inv[:, :3, :3] = Rt
        dx = (d[:, :3] * self.translation_scale).to(viewmats.dtype)
        inv[:, :3, 3] = -(Rt @ dx[..., None])[..., 0]
        inv[:, 3, 3] = 1.0
        return inv @ viewmats

    @torch.no_grad()
    def refined(self, viewmats: Tensor) -> Tensor:
        """All ``n`` cameras' refined camera_from_world [n, 4, 4] (no gradient)."""
        return self.forward(viewmats, torch.arange(len(self), device=viewmats.device))
