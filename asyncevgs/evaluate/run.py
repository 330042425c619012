"""``asyncevgs eval``: novel-view metrics of a trained run against a scene's sharp test views.

Protocol (the same for every method; recorded in metrics.json as ``protocol``):

1. The run's training RGB cameras (``RUN/cameras.json``) are aligned to the GT ones
   (``SCENE/gt/cameras.json``, matched by ``name``) by a similarity fitted on centres and rotations
   (:func:`asyncevgs.evaluate.align.fit_sim3`, shared with the poses bench). With GT poses it is the
   identity up to rounding.
2. Each test camera (``rgb_test/...`` in gt/cameras.json) is mapped through its inverse into the
   run's frame and rendered: ``psnr_aligned`` / ``ssim_aligned``.
3. Each test pose is then refined with the splats frozen: ``refine_steps`` Adam steps of the L1 +
   D-SSIM photometric loss on a 6-D camera-frame delta (axis-angle rotation, translation), as
   deblurring NeRF / 3DGS papers do; ``psnr`` / ``ssim`` / ``lpips`` are measured after it.

Images are compared at the run's training resolution (test frames box-downscaled by the same
factor), on display values in [0, 1]. LPIPS (AlexNet) is ``null`` with ``lpips_reason`` when its
weights are not on this machine.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from asyncevgs.errors import InputError
from asyncevgs.fileio import write_image, write_json


@dataclass
class EvalConfig:
    """Evaluation protocol settings (defaults are the project's protocol)."""

    refine_steps: int = 100  # test-pose refinement steps per view (0: none)
    refine_lr_rotation: float = 2e-3  # Adam rate of the axis-angle delta (radians)
    refine_lr_translation: float = 2e-3  # Adam rate of the translation delta, times the scene scale
    ssim_lambda: float = 0.2  # refinement loss: (1 - a) L1 + a (1 - SSIM)
    threads: int = 2  # torch CPU threads
    device: str = "auto"  # cpu | cuda | auto (cuda when a GPU is present: rendering then goes to gsplat)
    seed: int = 0  # no randomness is used; kept for the uniform interface


def se3_exp(xi: Tensor) -> Tensor:
    """4x4 rigid transform from a 6-vector (axis-angle rotation, translation), differentiable."""
    w, t = xi[:3], xi[3:]
    z = torch.zeros((), dtype=xi.dtype, device=xi.device)
    skew = torch.stack([torch.stack([z, -w[2], w[1]]), torch.stack([w[2], z, -w[0]]), torch.stack([-w[1], w[0], z])])
    top = torch.cat([torch.linalg.matrix_exp(skew), t[:, None]], dim=1)
    return torch.cat([top, torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=xi.dtype, device=xi.device)], dim=0)


def load_splats(run: Path) -> tuple[dict[str, Tensor], int]:
    from asyncevgs.train import checkpoint as ckpt

    path = run / "splats.ckpt"
    if not path.is_file():
        raise InputError("no splats.ckpt: train the run first (or let it finish)", run)
    d = ckpt.load(path)
    try:
        return {k: v.float() for k, v in d["params"].items()}, int(d["sh_degree"])
    except (KeyError, TypeError, AttributeError):
        raise InputError("not a splats checkpoint (params / sh_degree missing)", path) from None


def render(params: dict[str, Tensor], sh_degree: int, viewmat: Tensor, K: Tensor, width: int, height: int) -> Tensor:
    """Render [H,W,3] (unclamped) of trained parameters (log scales, logit opacities, SH)."""
    from asyncevgs.train.gaussians import activated, render_gaussians

    return render_gaussians(activated(params, sh_degree), viewmat, K, width, height, sh_degree)[0][0]


def refine_pose(params, sh_degree, T0: Tensor, K: Tensor, target: Tensor, scale: float, cfg: EvalConfig) -> tuple[Tensor, float]:
    """Refine camera_from_world ``T0`` [4,4] against ``target`` [H,W,3] with the splats frozen.

    Returns the refined pose and the final loss."""
    from asyncevgs.losses.blur import photometric_loss

    H, W = target.shape[:2]
    xi = torch.zeros(6, dtype=T0.dtype, device=T0.device, requires_grad=True)
    opt = torch.optim.Adam([xi], lr=1.0)  # per-component rates enter through lr_scale
    lr_scale = torch.tensor(
        [cfg.refine_lr_rotation] * 3 + [cfg.refine_lr_translation * scale] * 3, dtype=T0.dtype, device=T0.device
    )
    frozen = {k: v.detach() for k, v in params.items()}
    best = (float("inf"), T0)
    for i in range(cfg.refine_steps + 1):
        T = se3_exp(xi * lr_scale) @ T0
        img = render(frozen, sh_degree, T, K, W, H)
        loss = photometric_loss(img[None], target[None], cfg.ssim_lambda)
        if float(loss.detach()) < best[0]:
            best = (float(loss.detach()), T.detach())
        if i == cfg.refine_steps:
            break
        opt.zero_grad()
        loss.backward()
        if not torch.isfinite(xi.grad).all():
            break
        opt.step()
    return best[1], best[0]


def evaluate_run(
    run_dir: str | Path, scene_dir: str | Path, cfg: EvalConfig | None = None, progress: bool = True
) -> dict[str, Any]:
    """Score RUN on SCENE's test views; writes RUN/metrics.json and RUN/eval/ and returns the metrics."""
    from tqdm import tqdm

    from asyncevgs.evaluate.align import fit_sim3
    from asyncevgs.evaluate.lpips import load_lpips, lpips_value
    from asyncevgs.evaluate.metrics import psnr, ssim
    from asyncevgs.poses.gt import gt_cameras
    from asyncevgs.scene import frames_of, load_scene, read_json
    from asyncevgs.train.gaussians import scene_scale
    from asyncevgs.train.views import downscale_factor, load_image, scale_K

    cfg = cfg or EvalConfig()
    if cfg.device not in ("auto", "cpu", "cuda"):
        raise InputError(f"eval: unknown device {cfg.device!r} (cpu, cuda or auto)")
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise InputError("eval: device 'cuda' asked for but no CUDA GPU is available")
    dev = torch.device("cuda" if cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available()) else "cpu")
    t0 = time.perf_counter()
    torch.set_num_threads(cfg.threads)
    run, scene = Path(run_dir).resolve(), Path(scene_dir).resolve()
    for need in ("config.json", "cameras.json", "summary.json"):
        if not (run / need).is_file():
            raise InputError(f"not a finished run folder: {need} missing", run)
    if not (scene / "rgb_test").is_dir():
        raise InputError("eval needs the scene's sharp test views in rgb_test/", scene)
    run_cfg = read_json(run / "config.json")
    summary = read_json(run / "summary.json")
    params, sh_degree = load_splats(run)
    params = {k: v.to(dev) for k, v in params.items()}
    est = {f["name"]: f for f in frames_of(read_json(run / "cameras.json"), run / "cameras.json") if f.get("camera") == "rgb"}
    gt = gt_cameras(load_scene(scene))
    gt_train = [f for f in gt if f.get("camera") == "rgb" and f["name"] in est]
    tests = [f for f in gt if f.get("camera") == "rgb" and str(f.get("file", "")).startswith("rgb_test/")]
    if not gt_train:
        raise InputError("no training camera of the run matches a GT camera by name", run / "cameras.json")
    if not tests:
        raise InputError("gt/cameras.json lists no rgb_test/ camera", scene)
    E = np.array([est[f["name"]]["camera_from_world"] for f in gt_train], np.float64)
    Gm = np.array([f["camera_from_world"] for f in gt_train], np.float64)
    sim = fit_sim3(E, Gm)
    to_run = sim.inverse()
    scale = scene_scale(E)
    factor = downscale_factor(tests[0]["width"], int(run_cfg.get("max_width", 0)))
    lp_model, lp_reason = load_lpips()
    views = []
    (run / "eval").mkdir(exist_ok=True)
    for f in tqdm(tests, desc="eval test views", disable=not progress, dynamic_ncols=True):
        path = scene / f["file"]
        if not path.is_file():
            raise InputError(f"test view {f['name']} has no image {f['file']}", scene)
        target = torch.from_numpy(load_image(path, factor, (f["width"], f["height"])))
        H, W = target.shape[:2]
        K = torch.from_numpy(scale_K(f["K"], factor)).float().to(dev)
        T_al = torch.from_numpy(to_run.apply_camera_from_world(np.asarray(f["camera_from_world"], np.float64))).float().to(dev)
        with torch.no_grad():
            img_al = render(params, sh_degree, T_al, K, W, H).clamp(0, 1).cpu()
        T_ref = refine_pose(params, sh_degree, T_al, K, target.to(dev), scale, cfg)[0] if cfg.refine_steps else T_al
        with torch.no_grad():
            img = render(params, sh_degree, T_ref, K, W, H).clamp(0, 1).cpu()
        v = {
            "name": f["name"],
            "psnr": psnr(img, target),
            "ssim": ssim(img, target),
            "psnr_aligned": psnr(img_al, target),
            "ssim_aligned": ssim(img_al, target),
            "lpips": None if lp_model is None else lpips_value(lp_model, img, target),
        }
        views.append(v)
        stem = f["name"].replace("/", "_")
        write_image(run / "eval" / f"{stem}.png", (img.numpy() * 255 + 0.5).astype(np.uint8))
        write_image(run / "eval" / f"{stem}_aligned.png", (img_al.numpy() * 255 + 0.5).astype(np.uint8))

    def mean(k: str) -> float | None:
        vals = [v[k] for v in views if v[k] is not None]
        return float(np.mean(vals)) if vals else None

    metrics = {
        "psnr": mean("psnr"),
        "ssim": mean("ssim"),
        "lpips": mean("lpips"),
        "lpips_reason": lp_reason,
        "psnr_aligned": mean("psnr_aligned"),
        "ssim_aligned": mean("ssim_aligned"),
        "views": views,
        "method": run_cfg.get("method"),
        "train_seconds": summary.get("train_seconds"),
        "num_gaussians": summary.get("num_gaussians"),
        "steps": summary.get("steps"),
        "complete": summary.get("complete"),
        "protocol": {
            "alignment": "sim3 on training RGB cameras (centres + rotations)",
            "sim3": sim.to_json(),
            "aligned_on": len(gt_train),
            "test_views": len(tests),
            "resolution": [W, H],
            "downscale": factor,
            "test_pose_refinement": asdict(cfg),
            "ssim": "11x11 Gaussian (sigma 1.5), valid, display values",
        },
        "eval_seconds": round(time.perf_counter() - t0, 2),
    }
    write_json(run / "metrics.json", metrics)
    return metrics
