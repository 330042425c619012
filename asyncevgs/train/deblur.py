"""The deblur MLP of Deblurring-3DGS (camera-motion variant), as SPEC and the paper's supplement give it.

Per Gaussian, an 85-dim input: sin/cos encoding of the position (L=3: 18 dims) and of the view
(L=10: 60 dims), the raw (log) scale (3) and raw quaternion (4), all detached. Three Linear+ReLU
layers of width 64, then three heads: position 3x4 = 12, scale 3x5 = 15, rotation 4x5 = 20.
Sub-frame k (k = 0..3) moves each mean by ``lambda_p * scene_scale * dp_k`` and multiplies scale and
quaternion by ``clamp(lambda_s * raw + (1 - lambda_s), 1.0, 1.1)``; sub-frame 4 keeps the mean and
takes the 5th scale / rotation factors. The N = 5 renders are averaged into the blurred frame.
Not used at test time.

**View direction.** Deblurring-3DGS's code feeds the camera centre, repeated for every Gaussian,
as its "view direction". We keep that choice: the blur is a property of the frame (the camera's
motion during its exposure), and the camera centre is what tells the MLP which frame it is
deforming for, while a per-Gaussian unit direction would mostly re-encode the position. To make the
encoding independent of the scene's units (estimated poses have arbitrary scale), positions and the
camera centre enter as ``(x - centre) / scene_scale`` (``centre``: the mean training-camera centre),
and position offsets are scaled back by ``scene_scale``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from asyncevgs.errors import check_shape
from asyncevgs.train.config import DeblurConfig


def sincos_encoding(x: Tensor, n_freqs: int) -> Tensor:
    """NeRF encoding without the raw input: [..., D] -> [..., 2 * D * n_freqs] (sin then cos per freq)."""
    freqs = 2.0 ** torch.arange(n_freqs, dtype=x.dtype, device=x.device) * torch.pi
    xf = x[..., None, :] * freqs[:, None]  # [..., F, D]
    return torch.cat([torch.sin(xf), torch.cos(xf)], dim=-1).flatten(-2)


class DeblurMLP(nn.Module):
    """Per-Gaussian sub-frame deformations. ``forward`` returns (dpos [N,4,3], fscale [N,5,3], frot [N,5,4])."""

    def __init__(self, cfg: DeblurConfig):
        super().__init__()
        self.cfg = cfg
        self.n_sub = cfg.n_sub
        d_in = 3 * 2 * cfg.pos_freqs + 3 * 2 * cfg.view_freqs + 3 + 4
        layers: list[nn.Module] = []
        for i in range(cfg.depth):
            layers += [nn.Linear(d_in if i == 0 else cfg.width, cfg.width), nn.ReLU()]
        self.trunk = nn.Sequential(*layers)
        self.head_p = nn.Linear(cfg.width, 3 * (cfg.n_sub - 1))
        self.head_s = nn.Linear(cfg.width, 3 * cfg.n_sub)
        self.head_r = nn.Linear(cfg.width, 4 * cfg.n_sub)

    @property
    def input_dim(self) -> int:
        return self.trunk[0].in_features

    def features(self, means_n: Tensor, view_n: Tensor, log_scales: Tensor, quats: Tensor) -> Tensor:
        """The 85-dim input [N, 85] from normalised means [N,3], normalised camera centre [3],
        log scales [N,3] and raw quaternions [N,4] (all detached)."""
        N = check_shape("means_n", means_n, ("N", 3))["N"]
        check_shape("log_scales", log_scales, (N, 3))
        check_shape("quats", quats, (N, 4))
        check_shape("view_n", view_n, (3,))
        pos = sincos_encoding(means_n.detach(), self.cfg.pos_freqs)
        view = sincos_encoding(view_n.detach().to(means_n.dtype), self.cfg.view_freqs).expand(N, -1)
        return torch.cat([pos, view, log_scales.detach(), quats.detach()], dim=-1)

    def forward(self, means_n: Tensor, view_n: Tensor, log_scales: Tensor, quats: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        h = self.trunk(self.features(means_n, view_n, log_scales, quats))
        N, S = h.shape[0], self.n_sub
        ls, _ = self.cfg.gains()
        fs = torch.clamp(ls * self.head_s(h) + (1.0 - ls), 1.0, 1.1).reshape(N, S, 3)
        fr = torch.clamp(ls * self.head_r(h) + (1.0 - ls), 1.0, 1.1).reshape(N, S, 4)
        return self.head_p(h).reshape(N, S - 1, 3), fs, fr


def sub_frame_gaussians(
    mlp: DeblurMLP,
    means: Tensor,
    log_scales: Tensor,
    quats: Tensor,
    cam_centre: Tensor,
    centre: Tensor,
    scale: float,
) -> list[tuple[Tensor, Tensor, Tensor]]:
    """The N sub-frames' (means [N,3], linear scales [N,3], quats [N,4]) for one view.

    ``cam_centre`` [3] is the view's camera centre, ``centre`` [3] / ``scale`` the normalisation
    (mean training-camera centre, gsplat scene scale). Sub-frames 0..N-2 are shifted; the last
    keeps the means."""
    _, lp = mlp.cfg.gains()
    dpos, fs, fr = mlp((means - centre) / scale, (cam_centre - centre) / scale, log_scales, quats)
    lin = torch.exp(log_scales)
    out = []
    for k in range(mlp.n_sub):
        m = means + lp * scale * dpos[:, k] if k < mlp.n_sub - 1 else means
        out.append((m, lin * fs[:, k], quats * fr[:, k]))
    return out
