"""Evaluation metrics: ``image`` (PSNR, SSIM, per-channel alignment), ``lpips`` (LPIPS from local
weights, or n/a with a reason), ``mesh`` (Chamfer-L1, normal consistency, F-score)."""
