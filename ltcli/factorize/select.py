"""``--brdf auto``: fit the cheaper BRDF models first, move to a richer one only when it pays.

Order: lambert -> ggx -> latent (the latent model only when a prior is given). Each model is
fitted on the train samples and scored by ``validation_error`` (sRGB MSE) on held-out samples;
the richer model is kept only when it lowers the validation error by more than ``MARGIN``
(relative: err_rich < (1 - MARGIN) * err_cheap) and by more than ``ABS_MARGIN`` (sRGB MSE
1e-5 = a 50 dB PSNR: below that both models already reproduce the images and differences are
optimization noise), otherwise the search stops. The decision and
every number behind it are returned for the manifest and the log.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import torch

from ltcli.factorize.samples import SurfaceSamples
from ltcli.factorize.train import FactorizeConfig, FitResult, fit, validation_error
from ltcli.lights import LightGrid
from ltcli.reflectance.prior import BRDFPrior

#: relative validation-error drop a richer model must achieve to be chosen
MARGIN = 0.10
ABS_MARGIN = 1e-5
ORDER = ("lambert", "ggx", "latent")


def select_model(train: SurfaceSamples, val: SurfaceSamples, grid: LightGrid, config: FactorizeConfig,
                 prior: BRDFPrior | None = None,
                 on_fit: Callable[[str], Callable[[int, dict[str, float]], None] | None] | None = None,
                 online: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
                 ) -> tuple[FitResult, dict]:
    """(the chosen fit, {"chosen", "margin", "val_error": {kind: err}, "steps": [reasons]})."""
    kinds = [k for k in ORDER if k != "latent" or prior is not None]
    best: FitResult | None = None
    best_err = float("inf")
    report: dict = {"margin": MARGIN, "abs_margin": ABS_MARGIN, "val_error": {}, "steps": []}
    for kind in kinds:
        res = fit(train, grid, replace(config, brdf=kind), prior, progress=on_fit(kind) if on_fit else None,
                  online=online)
        err = validation_error(res.model, val, config.device)
        report["val_error"][kind] = err
        if best is None:
            best, best_err = res, err
            report["steps"].append(f"{kind}: validation sRGB MSE {err:.3g} (baseline)")
            continue
        if err < (1.0 - MARGIN) * best_err and best_err - err > ABS_MARGIN:
            report["steps"].append(f"{kind}: {err:.3g} < (1 - {MARGIN}) x {best_err:.3g} by > {ABS_MARGIN:g} "
                                   f"-> take {kind}")
            best, best_err = res, err
        else:
            report["steps"].append(f"{kind}: {err:.3g} not below (1 - {MARGIN}) x {best_err:.3g} by > {ABS_MARGIN:g} "
                                   f"-> keep {best.model.kind}")
            break
    assert best is not None
    report["chosen"] = best.model.kind
    return best, report
