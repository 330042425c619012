"""Evaluation of reconstructions: image metrics, camera alignment and LPIPS.

Kept import-light on purpose: import the submodule you need.

- :mod:`asyncevgs.evaluate.metrics` -- ``psnr``, ``ssim`` (skimage-equal, float64) on display images.
- :mod:`asyncevgs.evaluate.align` -- ``Sim3``, ``fit_sim3``, ``pose_errors``: the one similarity
  alignment of estimated cameras to ground truth shared by evaluation and the poses benchmark.
- :mod:`asyncevgs.evaluate.lpips` -- LPIPS (AlexNet, v0.1) without torchvision; ``load_lpips``
  returns ``(None, reason)`` when the weight files are not on this machine.
"""
