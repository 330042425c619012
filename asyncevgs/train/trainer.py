"""The trainer every method shares: one step reads batch -> render -> losses dict -> step -> log.

``Trainer`` holds the Gaussians, their optimisers, the densification strategy and the method's blur
model (``bags``: the blur proposal network; every other method but ``3dgs``: the deblur MLP), over in-memory :class:`~asyncevgs.train.views.Views`; file
handling, checkpoints on disk, logs and signals live in :mod:`asyncevgs.train.run`. A step whose
loss or any gradient is NaN / Inf is skipped (no optimiser or strategy update) and counted.
:class:`~asyncevgs.train.stage2.EventTrainer` adds event views, Stage 2's losses and pose
refinement through the hooks ``rgb_viewmat``, ``losses``, ``extra_params`` / ``extra_optimizers``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from torch import Tensor

from asyncevgs.losses.blur import blur_loss, photometric_loss
from asyncevgs.render import DefaultStrategyFixed
from asyncevgs.train import gaussians as G
from asyncevgs.train.bags import BlurProposalNet, blurred_prediction, check_scales_fit, downscale_target, scale_at
from asyncevgs.train.config import TrainConfig
from asyncevgs.train.deblur import DeblurMLP, sub_frame_gaussians
from asyncevgs.train.views import Views, scale_K


def view_order(seed: int, step: int, n_views: int) -> int:
    """The view trained at ``step``: each epoch visits every view once, in a seeded random order."""
    epoch, k = divmod(step, n_views)
    return int(np.random.default_rng([seed, epoch]).permutation(n_views)[k])


def merge_sub_infos(infos: list[dict[str, Any]]) -> dict[str, Any]:
    """One strategy ``info`` for N sub-frame renders of the same Gaussians.

    The screen-space gradient is the sum of the sub-frames' (each sees 1/N of the blurred frame's
    loss, so the sum is on the scale of a single render's), radii the largest per Gaussian."""
    merged = dict(infos[-1])
    grads = [i["means2d"].grad for i in infos if i["means2d"].grad is not None]
    m2 = infos[-1]["means2d"].detach().clone()
    m2.grad = torch.stack(grads).sum(0) if grads else torch.zeros_like(m2)
    merged["means2d"] = m2
    merged["radii"] = torch.stack([i["radii"] for i in infos]).amax(0)
    return merged


class Trainer:
    """Gaussians + optimisers + strategy (+ deblur MLP or blur proposal network) over a set of training views."""

    def __init__(self, cfg: TrainConfig, views: Views, xyz: np.ndarray, rgb: np.ndarray):
        self.cfg = cfg
        self.device = torch.device(cfg.device)
        self.views = views
        self.scale = G.scene_scale(views.viewmats.double().numpy())
        self.centre = views.camera_centres().mean(0).to(self.device)
        gen = torch.Generator().manual_seed(cfg.seed)
        self.params = G.init_params(xyz, rgb, cfg, gen).to(self.device)
        self.optimizers = G.make_optimizers(self.params, cfg, self.scale)
        s = cfg.strategy
        self.strategy = DefaultStrategyFixed(
            refine_start_iter=s.refine_start_iter,
            refine_stop_iter=s.refine_stop_iter,
            refine_every=s.refine_every,
            reset_every=s.reset_every,
            grow_grad2d=s.grow_grad2d,
            prune_opa=s.prune_opa,
            cap_max=s.cap_max,
        )
        self.strategy.check_sanity(self.params, self.optimizers)
        self.strategy_state = self.strategy.initialize_state(scene_scale=self.scale)
        self.mlp: DeblurMLP | None = None
        self.mlp_opt: torch.optim.Optimizer | None = None
        self.bpn: BlurProposalNet | None = None
        self.bpn_opt: torch.optim.Optimizer | None = None
        self._targets: dict[int, Tensor] = {}  # bags: the training frames per downscale factor
        if cfg.method == "bags":
            check_scales_fit(cfg.bags, views.width, views.height)
            torch.manual_seed(cfg.seed)
            self.bpn = BlurProposalNet(cfg.bags, len(views)).to(self.device)
            self.bpn_opt = torch.optim.Adam(self.bpn.parameters(), lr=cfg.bags.lr)
        elif cfg.method != "3dgs":
            torch.manual_seed(cfg.seed)
            self.mlp = DeblurMLP(cfg.deblur).to(self.device)
            self.mlp_opt = torch.optim.Adam(self.mlp.parameters(), lr=cfg.lr.mlp)
        self.step = 0
        self.skipped = 0
        self.timing = {"render": 0.0, "backward": 0.0, "total": 0.0, "steps": 0}

    # ---- rendering ---------------------------------------------------------------------------
    def render(
        self,
        viewmat: Tensor,
        K: Tensor,
        width: int,
        height: int,
        sh_degree: int | None = None,
        gaussians: dict[str, Tensor] | None = None,
        render_mode: str = "RGB",
    ) -> tuple[Tensor, dict[str, Any]]:
        """Render [1,H,W,3] (unclamped; [1,H,W,4] for "RGB+ED") at camera_from_world ``viewmat`` [4,4] (sharp,
        no deblur MLP or BPN)."""
        deg = self.cfg.sh_degree if sh_degree is None else sh_degree
        g = gaussians if gaussians is not None else G.activated(self.params, deg)
        t0 = time.perf_counter()
        img, info = G.render_gaussians(g, viewmat.to(self.device), K.to(self.device), width, height, deg, render_mode)
        self.timing["render"] += time.perf_counter() - t0
        return img, info

    def rgb_viewmat(self, idx: int) -> Tensor:
        """camera_from_world [4,4] of RGB view ``idx`` as trained (refined where a method refines poses)."""
        return self.views.viewmats[idx]

    def sub_frame_renders(self, idx: int, sh_degree: int) -> tuple[list[Tensor], list[dict[str, Any]]]:
        """The deblur MLP's N sub-frame renders of training view ``idx``."""
        assert self.mlp is not None
        viewmat = self.rgb_viewmat(idx)
        v = self.views
        centre_cam = v.camera_centres()[idx].to(self.device)
        act = G.activated(self.params, sh_degree)
        subs = sub_frame_gaussians(
            self.mlp, self.params["means"], self.params["scales"], self.params["quats"], centre_cam, self.centre, self.scale
        )
        renders, infos = [], []
        for means, scales, quats in subs:
            g = {**act, "means": means, "scales": scales, "quats": quats}
            img, info = self.render(viewmat, v.Ks[idx], v.width, v.height, sh_degree, g)
            renders.append(img)
            infos.append(info)
        return renders, infos

    # ---- one step ----------------------------------------------------------------------------
    def losses(self, idx: int, sh_degree: int) -> tuple[Tensor, dict[str, Tensor], list[dict[str, Any]]]:
        """(total loss, the losses dict (unweighted, for the log), render infos for the strategy) of
        training view ``idx``."""
        if self.bpn is not None:
            return self.bags_losses(idx, sh_degree)
        target = self.views.images[idx : idx + 1].to(self.device)
        a = self.cfg.ssim_lambda
        if self.mlp is None:
            img, info = self.render(self.rgb_viewmat(idx), self.views.Ks[idx], self.views.width, self.views.height, sh_degree)
            loss = photometric_loss(img, target, a)
            return loss, {"photometric": loss}, [info]
        renders, infos = self.sub_frame_renders(idx, sh_degree)
        loss = blur_loss(renders, target, a)
        return loss, {"blur": loss}, infos

    def bags_losses(self, idx: int, sh_degree: int) -> tuple[Tensor, dict[str, Tensor], list[dict[str, Any]]]:
        """bags: the sharp render of view ``idx`` at the step's scale, blurred by the BPN (after the warm-up),
        against the frame box-downscaled to that scale: L1 + D-SSIM + ``mask_weight * mean(m)``."""
        assert self.bpn is not None
        b, v = self.cfg.bags, self.views
        scale = scale_at(b, self.step)
        f = b.downscales[scale]
        if f not in self._targets:
            self._targets[f] = downscale_target(v.images, f)
        target = self._targets[f][idx : idx + 1].to(self.device)
        H, W = target.shape[1:3]
        warm = self.step < b.warmup_steps
        mode = "RGB+ED" if b.use_depth and not warm else "RGB"
        K = torch.from_numpy(scale_K(v.Ks[idx].numpy(), f)).to(v.Ks.dtype)
        out, info = self.render(self.rgb_viewmat(idx), K, W, H, sh_degree, render_mode=mode)
        sharp, depth = out[..., :3], (out[..., 3:] if mode == "RGB+ED" else None)
        if warm:
            loss = photometric_loss(sharp, target, self.cfg.ssim_lambda)
            return loss, {"blur": loss, "mask": torch.zeros((), device=self.device)}, [info]
        pred, mask = blurred_prediction(self.bpn, sharp, depth, idx, scale)
        photo = photometric_loss(pred, target, self.cfg.ssim_lambda)
        m = mask.mean()
        return photo + b.mask_weight * m, {"blur": photo, "mask": m}, [info]

    def strategy_info(self, infos: list[dict[str, Any]]) -> dict[str, Any]:
        """The densification strategy's ``info`` for the step's renders (one camera: sub-frames merged)."""
        return infos[0] if len(infos) == 1 else merge_sub_infos(infos)

    def extra_params(self) -> list[Tensor]:
        """Parameters besides the Gaussians' (deblur MLP or BPN; subclasses add poses, contrast)."""
        nets = [n for n in (self.mlp, self.bpn) if n is not None]
        return [p for n in nets for p in n.parameters()]

    def extra_optimizers(self) -> list[torch.optim.Optimizer]:
        """Optimisers of :meth:`extra_params` (stepped and zeroed with the Gaussians')."""
        return [o for o in (self.mlp_opt, self.bpn_opt) if o is not None]

    def _all_params(self) -> list[Tensor]:
        return list(self.params.values()) + self.extra_params()

    def train_step(self) -> dict[str, float]:
        """One optimisation step at ``self.step``; returns the losses (floats) and ``skipped``."""
        t0 = time.perf_counter()
        step, cfg = self.step, self.cfg
        idx = view_order(cfg.seed, step, len(self.views))
        deg = G.sh_degree_at(cfg, step)
        for pg in self.optimizers["means"].param_groups:
            pg["lr"] = G.means_lr(cfg, self.scale, step)
        loss, losses, infos = self.losses(idx, deg)
        for info in infos:
            self.strategy.step_pre_backward(self.params, self.optimizers, self.strategy_state, step, info)
        tb = time.perf_counter()
        loss.backward()
        self.timing["backward"] += time.perf_counter() - tb
        # one reduction per tensor: a NaN / Inf anywhere makes its sum non-finite
        sums = [p.grad.sum() for p in self._all_params() if p.grad is not None]
        ok = bool(torch.isfinite(loss)) and bool(torch.isfinite(torch.stack(sums)).all() if sums else True)
        if ok:
            for opt in [*self.optimizers.values(), *self.extra_optimizers()]:
                opt.step()
            self.strategy.step_post_backward(
                self.params, self.optimizers, self.strategy_state, step, self.strategy_info(infos), packed=False
            )
        else:
            self.skipped += 1
        for opt in [*self.optimizers.values(), *self.extra_optimizers()]:
            opt.zero_grad(set_to_none=True)
        self.step += 1
        self.timing["total"] += time.perf_counter() - t0
        self.timing["steps"] += 1
        out = {k: float(v.detach()) for k, v in losses.items()}
        out["loss"] = float(loss.detach())
        out["skipped"] = float(not ok)
        return out

    @property
    def num_gaussians(self) -> int:
        return int(self.params["means"].shape[0])

    # ---- state -------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "skipped": self.skipped,
            "params": {k: v.detach().cpu().clone() for k, v in self.params.items()},
            "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
            "strategy": {k: (v.cpu().clone() if torch.is_tensor(v) else v) for k, v in self.strategy_state.items()},
            "mlp": None if self.mlp is None else self.mlp.state_dict(),
            "mlp_opt": None if self.mlp_opt is None else self.mlp_opt.state_dict(),
            "bpn": None if self.bpn is None else self.bpn.state_dict(),
            "bpn_opt": None if self.bpn_opt is None else self.bpn_opt.state_dict(),
        }

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        self.step, self.skipped = int(sd["step"]), int(sd["skipped"])
        self.params = torch.nn.ParameterDict({k: torch.nn.Parameter(v.to(self.device)) for k, v in sd["params"].items()})
        self.optimizers = G.make_optimizers(self.params, self.cfg, self.scale)
        for k, o in self.optimizers.items():
            o.load_state_dict(sd["optimizers"][k])
        self.strategy_state = {k: (v.to(self.device) if torch.is_tensor(v) else v) for k, v in sd["strategy"].items()}
        if self.mlp is not None:
            self.mlp.load_state_dict(sd["mlp"])
            assert self.mlp_opt is not None
            self.mlp_opt.load_state_dict(sd["mlp_opt"])
        if self.bpn is not None:
            self.bpn.load_state_dict(sd["bpn"])
            assert self.bpn_opt is not None
            self.bpn_opt.load_state_dict(sd["bpn_opt"])
