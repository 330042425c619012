"""Training: Gaussians, the deblur MLP, the shared trainer, presets and kill-safe runs."""
