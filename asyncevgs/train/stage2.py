"""Stage 2's trainer: RGB and event views together, the five losses, joint pose refinement.

One step reads: one RGB view (seeded epoch order) and ``event_pairs_per_step`` consecutive
event-view pairs (their own seeded epoch order over the P = M - 1 pairs) -> renders -> the losses
dict -> one optimiser step of Gaussians, deblur MLP, pose deltas (and c when learnt) -> log.

- RGB view: the deblur MLP's N sub-frame renders (L_blur) and, for L_reg-r, the sharp render at
  the view's own (refined) pose.
- Event pair (k, k+1): both views rendered in colour at the event camera's K and size; L_evs on
  their linearised gray renders (``evs_gamma``) with the signed counts of [t_k, t_k+1); L_struct and L_reg-e on both renders
  (L_reg-e against G_ref, the frozen Stage 1 model, rendered at the same pose without gradient).
- Every term is built lazily: a term with weight 0 renders nothing and has exactly zero gradient
  (``lsenerf`` = blur + evs, no G_ref, no pose refinement).
- Densification's statistics come from the RGB view's renders (sub-frames and own pose) as one
  camera (their screen-space gradients summed, as for deblurgs). With ``densify_from_events`` each
  event render of the RGB views' size is another camera, as gsplat sees a batch; a Gaussian's mean
  gradient norm is then averaged over the cameras that see it, and event renders with small losses
  pull it down (lsenerf grew a third fewer Gaussians that way), so it is off by default.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor

from asyncevgs.losses.blur import blur_loss
from asyncevgs.losses.events import DEFAULT_CONTRAST, event_loss, to_gray
from asyncevgs.losses.regularizers import reg_event_loss, reg_rgb_loss
from asyncevgs.losses.structure import StructureConfig, structure_loss
from asyncevgs.losses.weights import weighted_total
from asyncevgs.train import gaussians as G
from asyncevgs.train.config import TrainConfig
from asyncevgs.train.event_views import EventViews
from asyncevgs.train.pose_opt import CameraOpt
from asyncevgs.train.trainer import Trainer, merge_sub_infos, view_order
from asyncevgs.train.views import Views


def stage2_weights(cfg: TrainConfig) -> dict[str, float]:
    """The loss weights a method trains with (``lsenerf``: blur + evs; ablations zero their term)."""
    w = {k: float(v) for k, v in vars(cfg.stage2.weights).items()}
    if cfg.method == "lsenerf":
        w.update(struct=0.0, reg_r=0.0, reg_e=0.0)
    return w


def stack_camera_infos(infos: list[dict[str, Any]]) -> dict[str, Any]:
    """One strategy ``info`` for renders from C cameras of one size: means2d (with its grad) and radii
    stacked to [C, N, 2], ``n_cameras`` 1 (each render's loss is not averaged over the C cameras)."""
    if len(infos) == 1:
        return infos[0]
    merged = dict(infos[0])
    grads = [i["means2d"].grad if i["means2d"].grad is not None else torch.zeros_like(i["means2d"]) for i in infos]
    m2 = torch.cat([i["means2d"].detach() for i in infos])
    m2.grad = torch.cat(grads)
    merged.update(means2d=m2, radii=torch.cat([i["radii"] for i in infos]), n_cameras=1)
    return merged


def pair_order(seed: int, step: int, j: int, per_step: int, n_pairs: int) -> int:
    """The ``j``-th event pair of ``step``: every pair once per epoch, in a seeded random order."""
    return view_order(seed + 7919, step * per_step + j, n_pairs)


class EventTrainer(Trainer):
    """:class:`Trainer` + event views, Stage 2's losses and per-view pose deltas."""

    def __init__(
        self,
        cfg: TrainConfig,
        views: Views,
        xyz: np.ndarray,
        rgb: np.ndarray,
        events: EventViews,
        g_ref: dict[str, Any] | None = None,
        contrast: float | None = None,
    ):
        super().__init__(cfg, views, xyz, rgb)
        s2 = cfg.stage2
        self.events = events
        self.weights = stage2_weights(cfg)
        if self.weights["struct"] > 0 and events.weights is None:
            events.compute_weights(s2.struct_dilation)
        self.struct_cfg = StructureConfig(dilation=s2.struct_dilation)
        if self.weights["reg_e"] > 0 and g_ref is None:
            raise ValueError("L_reg-e has a weight but no Stage 1 model (G_ref) was given")
        if g_ref is not None:  # frozen, on the training device
            g_ref = {
                "params": {k: v.detach().to(self.device) for k, v in g_ref["params"].items()},
                "sh_degree": int(g_ref["sh_degree"]),
            }
        self.g_ref = g_ref
        # event view -> (step drawn, viewmat drawn at, G_ref render or None until redrawn after a resume)
        self._ref_cache: dict[int, tuple[int, Tensor, Tensor | None]] = {}
        c0 = s2.contrast if s2.contrast is not None else (contrast if contrast is not None else DEFAULT_CONTRAST)
        self.log_c = torch.nn.Parameter(torch.tensor(math.log(c0), device=self.device), requires_grad=s2.learn_contrast)
        self.c_opt = torch.optim.Adam([self.log_c], lr=s2.contrast_lr) if s2.learn_contrast else None
        self.pose_opt: CameraOpt | None = None
        self.pose_optim: torch.optim.Optimizer | None = None
        if s2.pose_opt:
            self.pose_opt = CameraOpt(len(views) + len(events), self.scale).to(self.device)
            self.pose_optim = torch.optim.Adam(self.pose_opt.parameters(), lr=s2.pose_lr, weight_decay=s2.pose_reg)

    # ---- poses -------------------------------------------------------------------------------
    def _refine(self, viewmat: Tensor, cam_id: int) -> Tensor:
        if self.pose_opt is None:
            return viewmat.to(self.device)
        return self.pose_opt(viewmat[None].to(self.device), torch.tensor([cam_id], device=self.device))[0]

    def rgb_viewmat(self, idx: int) -> Tensor:
        return self._refine(self.views.viewmats[idx], idx)

    def event_viewmat(self, k: int) -> Tensor:
        return self._refine(self.events.viewmats[k], len(self.views) + k)

    def refined_viewmats(self) -> tuple[Tensor, Tensor]:
        """(RGB [M,4,4], event [E,4,4]) camera_from_world as trained, no gradient."""
        rgb, ev = self.views.viewmats.to(self.device), self.events.viewmats.to(self.device)
        if self.pose_opt is None:
            return rgb, ev
        allv = self.pose_opt.refined(torch.cat([rgb, ev]))
        return allv[: len(rgb)], allv[len(rgb) :]

    @property
    def contrast(self) -> Tensor:
        return self.log_c.exp()

    # ---- losses ------------------------------------------------------------------------------
    def _g_ref_render(self, k: int, viewmat: Tensor) -> Tensor:
        """G_ref's render [1,H,W,3] of event view ``k`` (cached, redrawn after ``ref_refresh_every`` steps)."""
        assert self.g_ref is not None
        every = self.cfg.stage2.ref_refresh_every
        hit = self._ref_cache.get(k)
        if hit is not None and every > 0 and self.step - hit[0] < every:
            if hit[2] is None:  # restored from a checkpoint: redraw at the stored pose (G_ref is frozen)
                hit = self._ref_cache[k] = (hit[0], hit[1], self._draw_ref(k, hit[1]))
            return hit[2]
        vm = viewmat.detach().clone()
        img = self._draw_ref(k, vm)
        self._ref_cache[k] = (self.step, vm, img)
        return img

    def _draw_ref(self, k: int, viewmat: Tensor) -> Tensor:
        assert self.g_ref is not None
        ev = self.events
        with torch.no_grad():
            deg = int(self.g_ref["sh_degree"])
            img, _ = G.render_gaussians(
                G.activated(self.g_ref["params"], deg),
                viewmat.to(self.device),
                ev.Ks[k].to(self.device),
                ev.width,
                ev.height,
                deg,
            )
        return img

    def losses(self, idx: int, sh_degree: int) -> tuple[Tensor, dict[str, Tensor], list[dict[str, Any]]]:
        v, ev, w, cfg = self.views, self.events, self.weights, self.cfg
        target = v.images[idx : idx + 1].to(self.device)
        renders, infos = self.sub_frame_renders(idx, sh_degree)
        event_infos: list[dict[str, Any]] = []  # one per event render (its own camera for densification)
        memo: dict[str, Any] = {}

        def own() -> Tensor:
            if "own" not in memo:
                img, info = self.render(self.rgb_viewmat(idx), v.Ks[idx], v.width, v.height, sh_degree)
                memo["own"] = img
                infos.append(info)
            return memo["own"]

        per = cfg.stage2.event_pairs_per_step
        pairs = [pair_order(cfg.seed, self.step, j, per, ev.num_pairs) for j in range(per)]

        def event_renders() -> tuple[Tensor, Tensor, list[int]]:
            """Renders [2P, H, W, 3] of the pairs' views (start views, then end views), their viewmats."""
            if "ev" not in memo:
                ids = [k for k in pairs] + [k + 1 for k in pairs]
                imgs, vms = [], []
                for k in ids:
                    vm = self.event_viewmat(k)
                    img, info = self.render(vm, ev.Ks[k], ev.width, ev.height, sh_degree)
                    imgs.append(img)
                    vms.append(vm)
                    if cfg.stage2.densify_from_events and (ev.width, ev.height) == (v.width, v.height):
                        event_infos.append(info)
                memo["ev"] = (torch.cat(imgs), torch.stack(vms), ids)
            return memo["ev"]

        def l_evs() -> Tensor:
            imgs, _, _ = event_renders()
            counts = torch.stack([ev.pair_counts(k) for k in pairs]).to(self.device)
            return event_loss(imgs[:per], imgs[per:], counts, self.contrast, gamma=cfg.stage2.evs_gamma, eps=cfg.stage2.evs_eps)

        def l_struct() -> Tensor:
            imgs, _, ids = event_renders()
            assert ev.weights is not None and ev.structures is not None
            return structure_loss(
                to_gray(imgs),
                ev.images[ids].to(self.device),
                ev.weights[ids].to(self.device),
                self.struct_cfg,
                ev.structures[ids].to(self.device),
            )

        def l_reg_e() -> Tensor:
            imgs, vms, ids = event_renders()
            ref = torch.cat([self._g_ref_render(k, vms[i]) for i, k in enumerate(ids)])
            return reg_event_loss(imgs, ref, cfg.stage2.reg_e_blur_sigma)

        terms = {
            "blur": lambda: blur_loss(renders, target, cfg.ssim_lambda),
            "reg_r": lambda: reg_rgb_loss(own(), torch.stack(renders), target, cfg.stage2.reg_blur_sigma),
            "evs": l_evs,
            "struct": l_struct,
            "reg_e": l_reg_e,
        }
        total, values = weighted_total(terms, w)
        if self.c_opt is not None:
            values["contrast"] = self.contrast.detach()
        self._n_rgb_infos = len(infos)
        return total, values, [*infos, *event_infos]

    def strategy_info(self, infos: list[dict[str, Any]]) -> dict[str, Any]:
        """After backward: the RGB view's renders merged into one camera, each event render its own."""
        n = self._n_rgb_infos
        return stack_camera_infos([merge_sub_infos(infos[:n]), *infos[n:]])

    # ---- parameters and state ----------------------------------------------------------------
    def extra_params(self) -> list[Tensor]:
        ps = super().extra_params()
        if self.pose_opt is not None:
            ps += list(self.pose_opt.parameters())
        return ps + ([self.log_c] if self.c_opt is not None else [])

    def extra_optimizers(self) -> list[torch.optim.Optimizer]:
        return super().extra_optimizers() + [o for o in (self.pose_optim, self.c_opt) if o is not None]

    def state_dict(self) -> dict[str, Any]:
        sd = super().state_dict()
        sd["pose_opt"] = None if self.pose_opt is None else self.pose_opt.state_dict()
        sd["pose_optim"] = None if self.pose_optim is None else self.pose_optim.state_dict()
        sd["log_c"] = self.log_c.detach().cpu().clone()
        sd["c_opt"] = None if self.c_opt is None else self.c_opt.state_dict()
        # the G_ref cache as (step, pose) pairs: a resumed run redraws the same renders
        sd["ref_cache"] = {str(k): {"step": v[0], "viewmat": v[1].cpu()} for k, v in self._ref_cache.items()}
        return sd

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        super().load_state_dict(sd)
        if self.pose_opt is not None:
            self.pose_opt.load_state_dict(sd["pose_opt"])
            assert self.pose_optim is not None
            self.pose_optim.load_state_dict(sd["pose_optim"])
        with torch.no_grad():
            self.log_c.copy_(sd["log_c"].to(self.device))
        if self.c_opt is not None:
            self.c_opt.load_state_dict(sd["c_opt"])
        self._ref_cache = {
            int(k): (int(v["step"]), v["viewmat"].to(self.device), None) for k, v in sd.get("ref_cache", {}).items()
        }
