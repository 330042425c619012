"""BAGS (Peng et al., ECCV 2024, "Blur Agnostic Gaussian Splatting through Multi-Scale Kernel Modeling"):
the RGB-only baseline whose blur model is 2-D, a per-view CNN on the sharp render.

**Blur Proposal Network (BPN).** From the sharp render of training view ``v`` (colour and, optionally, its
expected depth, both detached), a small CNN extracts features; they are concatenated with a learnt
embedding of ``v`` and a sin/cos encoding of the pixel position, and a 1x1-conv trunk maps every pixel
to a KxK kernel (softmax over its K^2 weights) and a mask ``m`` in [0, 1] (sigmoid). The blurred
prediction is ``m * (kernel applied to the sharp render) + (1 - m) * sharp``, compared with the captured
frame by L1 + D-SSIM; ``mask_weight * mean(m)`` keeps the blur where the frame needs it. Gradients reach
the Gaussians through the kernel application and the ``(1 - m)`` term, never through the BPN's input.

**Coarse to fine.** Training starts at a quarter of the training resolution with small kernels, then
moves to half and full resolution with larger ones (BAGS: 5, 9, 17); each scale adds one trunk layer
and has its own kernel and mask heads, so the coarse scales' layers keep serving the fine ones. The
first ``warmup_steps`` train the plain 3DGS loss on the sharp render (at the first scale).

At test time the BPN is dropped: the Gaussians are rendered sharp, as for ``deblurgs``' MLP.

**Where this differs from BAGS' paper and code** (read, not copied):

- the Gaussians train on this project's shared trainer (gsplat's model, learning rates and
  densification, the same poses, points and view order as ``3dgs`` / ``deblurgs``), not on
  Mip-Splatting's (no 3D smoothing filter; one densification threshold for every scale, where BAGS
  uses a higher one during the coarse scales);
- schedule: the warm-up is 1/40 of the steps and each coarse scale a tenth (the presets), where BAGS
  runs 250 + 3000 + 3000 steps and then restarts the learning-rate schedule for ~40k fine steps;
- sizes: the ``paper`` preset keeps BAGS' (kernels 5 / 9 / 17, 64-channel 5x5 convs, 64-wide trunk,
  32-dim embedding); ``cpu`` / ``demo`` use 16-channel 3x3 convs, a 16-wide trunk, a 16-dim embedding
  and kernels 5 / 7 / 9 (3 / 5 / 7 at 160 px) for the CPU's sake;
- the pixel-position encoding is our own sin/cos (16 channels, like BAGS'), the coarse targets are the
  training frames box-downscaled, and the kernels are applied by shifted multiply-adds (the values of
  BAGS' unfold product); its optional TV and depth losses and second single-scale network are left out.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from asyncevgs.errors import InputError, check_shape
from asyncevgs.train.config import BagsConfig


class _PixelKernels(torch.autograd.Function):
    """Per-pixel kernels as K^2 shifted multiply-adds (the unfold product without its [B,C,K^2,H,W] tensor)."""

    @staticmethod
    def forward(ctx, img: Tensor, weights: Tensor, k: int) -> Tensor:
        H, W = img.shape[-2:]
        r = k // 2
        pad = F.pad(img, (r, r, r, r))
        out = torch.zeros_like(img)
        for i in range(k * k):
            dy, dx = divmod(i, k)
            out.addcmul_(pad[:, :, dy : dy + H, dx : dx + W], weights[:, i : i + 1])
        ctx.save_for_backward(pad, weights)
        ctx.k = k
        return out

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, Tensor | None, None]:
        pad, weights = ctx.saved_tensors
        k, (H, W) = ctx.k, grad.shape[-2:]
        r = k // 2
        g_w = torch.empty_like(weights) if ctx.needs_input_grad[1] else None
        g_pad = torch.zeros_like(pad) if ctx.needs_input_grad[0] else None
        for i in range(k * k):
            dy, dx = divmod(i, k)
            if g_w is not None:  # sum over channels of window pixel x output gradient, in place
                win = pad[:, :, dy : dy + H, dx : dx + W]
                gi = g_w[:, i]
                torch.mul(win[:, 0], grad[:, 0], out=gi)
                for c in range(1, grad.shape[1]):
                    gi.addcmul_(win[:, c], grad[:, c])
            if g_pad is not None:
                g_pad[:, :, dy : dy + H, dx : dx + W].addcmul_(grad, weights[:, i : i + 1])
        return (None if g_pad is None else g_pad[:, :, r : r + H, r : r + W]), g_w, None


def apply_pixel_kernels(img: Tensor, weights: Tensor) -> Tensor:
    """Every pixel's own KxK kernel applied to its neighbourhood (zero padding outside the image).

    img: [B, C, H, W]; weights: [B, K*K, H, W] (K odd; row-major over the window, as ``F.unfold``
    orders it: weight ``dy * K + dx`` multiplies the pixel at offset ``(dy - K//2, dx - K//2)``).
    Returns [B, C, H, W]: ``out[b, c, y, x] = sum_i weights[b, i, y, x] * unfold(img)[b, c, i, y, x]``,
    computed by K^2 shifted multiply-adds (about 4x faster on CPU than the unfold product, same values)."""
    s = check_shape("img", img, ("B", "C", "H", "W"))
    kk = check_shape("weights", weights, (s["B"], "KK", s["H"], s["W"]))["KK"]
    k = int(round(kk**0.5))
    if k * k != kk or k % 2 == 0:
        raise InputError(f"weights: {kk} channels is not the square of an odd kernel size")
    return _PixelKernels.apply(img, weights, k)


def blend(sharp: Tensor, blurred: Tensor, mask: Tensor) -> Tensor:
    """BAGS' blurred prediction ``mask * blurred + (1 - mask) * sharp``: sharp, blurred [B, C, H, W],
    mask [B, 1, H, W] in [0, 1]. Returns [B, C, H, W]."""
    s = check_shape("sharp", sharp, ("B", "C", "H", "W"))
    check_shape("blurred", blurred, (s["B"], s["C"], s["H"], s["W"]))
    check_shape("mask", mask, (s["B"], 1, s["H"], s["W"]))
    return mask * blurred + (1.0 - mask) * sharp


def pixel_encoding(height: int, width: int, n_freqs: int, device: torch.device | None = None) -> Tensor:
    """sin / cos encoding of the pixel centres, resolution-free (positions in [0, 1] of the image):
    [1, 4 * n_freqs, H, W], channels sin(x f), cos(x f), sin(y f), cos(y f) for f = pi 2^j, j < n_freqs."""
    f = torch.pi * 2.0 ** torch.arange(n_freqs, dtype=torch.float32, device=device)
    x = (torch.arange(width, dtype=torch.float32, device=device) + 0.5) / width
    y = (torch.arange(height, dtype=torch.float32, device=device) + 0.5) / height
    xf, yf = f[:, None] * x, f[:, None] * y  # [F, W], [F, H]
    ex = torch.cat([torch.sin(xf), torch.cos(xf)])[:, None, :].expand(-1, height, -1)
    ey = torch.cat([torch.sin(yf), torch.cos(yf)])[:, :, None].expand(-1, -1, width)
    return torch.cat([ex, ey])[None]


def normalised_depth(depth: Tensor) -> Tensor:
    """Depth [B, 1, H, W] min-max normalised to [0, 1] per image (a constant image gives 0)."""
    lo = depth.amin(dim=(1, 2, 3), keepdim=True)
    hi = depth.amax(dim=(1, 2, 3), keepdim=True)
    return (depth - lo) / (hi - lo).clamp_min(1e-8)


def scale_at(cfg: BagsConfig, step: int) -> int:
    """Index of the scale (into ``kernel_sizes`` / ``downscales``) trained at ``step``."""
    return sum(step >= s for s in cfg.scale_steps)


def check_bags_config(cfg: BagsConfig) -> None:
    """Raise InputError unless the scales are consistent (odd kernels, one step per scale change, increasing)."""
    n = len(cfg.kernel_sizes)
    if n < 1 or len(cfg.downscales) != n or len(cfg.scale_steps) != n - 1:
        raise InputError(f"bags: {n} kernel sizes need as many downscales and {n - 1} scale steps")
    if any(k < 1 or k % 2 == 0 for k in cfg.kernel_sizes):
        raise InputError(f"bags: kernel sizes must be odd, got {cfg.kernel_sizes}")
    if any(d < 1 for d in cfg.downscales) or list(cfg.scale_steps) != sorted(cfg.scale_steps):
        raise InputError(f"bags: downscales must be >= 1 and scale steps increasing, got {cfg.downscales} / {cfg.scale_steps}")


def check_scales_fit(cfg: BagsConfig, width: int, height: int, window: int = 11) -> None:
    """Raise InputError when a scale's frames (``width x height`` training frames, downscaled) are smaller
    than the SSIM window of the loss."""
    f = max(cfg.downscales)
    if width // f < window or height // f < window:
        raise InputError(
            f"bags: {width}x{height} frames are {width // f}x{height // f} at 1/{f}, under the {window} px SSIM window "
            "(use smaller downscales)"
        )


class BlurProposalNet(nn.Module):
    """The BPN of ``n_views`` training views. ``forward(rgb, depth, view, scale)`` returns the kernel weights
    [1, K^2, H, W] (softmax over K^2; K = ``kernel_sizes[scale]``) and the mask [1, 1, H, W].

    The trunk and heads are 1x1 convolutions (per-pixel maps), bias-free as in BAGS' code."""

    def __init__(self, cfg: BagsConfig, n_views: int):
        super().__init__()
        check_bags_config(cfg)
        self.cfg = cfg
        c, ks = cfg.feat_channels, cfg.feat_kernel
        self.features = nn.Sequential(
            nn.Conv2d(4 if cfg.use_depth else 3, c, ks, padding=ks // 2),
            nn.ReLU(),
            nn.InstanceNorm2d(c),
            nn.Conv2d(c, c, ks, padding=ks // 2),
            nn.ReLU(),
            nn.InstanceNorm2d(c),
            nn.Conv2d(c, cfg.feat_out, 3, padding=1),
        )
        self.embedding = nn.Embedding(n_views, cfg.embed_dim)
        d_in = cfg.embed_dim + 4 * cfg.pos_freqs + cfg.feat_out
        self.trunk = nn.ModuleList(
            nn.Sequential(nn.Conv2d(d_in if i == 0 else cfg.hidden, cfg.hidden, 1, bias=False), nn.ReLU())
            for i in range(len(cfg.kernel_sizes))
        )
        self.kernel_heads = nn.ModuleList(nn.Conv2d(cfg.hidden, k * k, 1, bias=False) for k in cfg.kernel_sizes)
        self.mask_heads = nn.ModuleList(nn.Conv2d(cfg.hidden, 1, 1, bias=False) for _ in cfg.kernel_sizes)

    def forward(self, rgb: Tensor, depth: Tensor | None, view: int, scale: int) -> tuple[Tensor, Tensor]:
        """rgb [1, 3, H, W] and depth [1, 1, H, W] (None unless ``use_depth``) of view ``view``, detached here."""
        s = check_shape("rgb", rgb, (1, 3, "H", "W"))
        H, W = s["H"], s["W"]
        x = rgb.detach()
        if self.cfg.use_depth:
            if depth is None:
                raise InputError("bags: this BPN needs the render's depth (use_depth)")
            check_shape("depth", depth, (1, 1, H, W))
            x = torch.cat([x, normalised_depth(depth.detach())], 1)
        emb = self.embedding.weight[view][None, :, None, None].expand(-1, -1, H, W)
        h = torch.cat([emb, pixel_encoding(H, W, self.cfg.pos_freqs, rgb.device), self.features(x)], 1)
        for layer in self.trunk[: scale + 1]:
            h = layer(h)
        return torch.softmax(self.kernel_heads[scale](h), dim=1), torch.sigmoid(self.mask_heads[scale](h))


def downscale_target(images: Tensor, factor: int) -> Tensor:
    """Box-downscaled frames [M, H // f, W // f, 3] of [M, H, W, 3] (the rest cropped), as ``views`` scales files."""
    if factor == 1:
        return images
    return F.avg_pool2d(images.permute(0, 3, 1, 2), factor).permute(0, 2, 3, 1).contiguous()


def blurred_prediction(bpn: BlurProposalNet, sharp: Tensor, depth: Tensor | None, view: int, scale: int) -> tuple[Tensor, Tensor]:
    """(BAGS' blurred prediction [1, H, W, 3], the mask [1, H, W, 1]) of the sharp render [1, H, W, 3]
    (channels-last, as renders are) and its depth [1, H, W, 1] or None."""
    rgb = sharp.permute(0, 3, 1, 2)
    d = None if depth is None else depth.permute(0, 3, 1, 2)
    weights, mask = bpn(rgb, d, view, scale)
    out = blend(rgb, apply_pixel_kernels(rgb, weights), mask)
    return out.permute(0, 2, 3, 1), mask.permute(0, 2, 3, 1)
