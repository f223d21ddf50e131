"""``ltrace bench factorize``: the numbers behind the factorization's targets.

- **Ceiling** (``shading_ceiling``): ground-truth albedo and light through ltrace's own shading
  (``ltcli.reflectance.shading``) at the visibility artifact's points, normals and visibility,
  against the observed (un-composited) pixels. On an oracle scene (``ltrace synth --oracle
  --direct-only``: Lambertian parts, a light piecewise constant on the grid, exact Embree
  visibility) this is what a perfect factorization would score; the rest is Monte Carlo noise,
  pixel footprints (a pixel averages what its centre's point and normal stand for) and texels
  partly shadowed (one visibility decision per texel centre).
- **Tables**: ``write_results`` merges each run's sections into ``results.json`` and rewrites
  ``results.md`` (one markdown table per section) in the output folder.

PSNRs are ``ltcli.metrics.image.psnr`` (sRGB, foreground samples), as the stage's rerender_psnr.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from ltcli.dataset import Dataset
from ltcli.errors import LtraceError
from ltcli.factorize.evaluate import ground_truth_albedo, ground_truth_light
from ltcli.factorize.inputs import light_grid_of, load_view, visibility_views
from ltcli.metrics.image import psnr
from ltcli.reflectance.shading import contributing_pairs, shade


def shading_ceiling(ds: Dataset, vis_dir: Path) -> dict[str, float]:
    """{"psnr" (all views' foreground samples pooled), "psnr_min_view", "radiance_ratio" (mean of
    rendered / observed, per channel averaged), "samples", "views"} of the ground-truth albedo and
    light rendered through ltrace's shading (Lambertian: f = albedo / pi)."""
    names = visibility_views(vis_dir)
    grid = light_grid_of(vis_dir, names[0])
    light = ground_truth_light(ds, grid)
    if light is None:
        raise LtraceError(f"{ds.artifact.ref} has no ground-truth light; the ceiling needs one")
    ours, seen, per_view = [], [], []
    for i, name in enumerate(names):
        s, m = load_view(ds, vis_dir, name, grid, i)
        gt = ground_truth_albedo(m)
        if gt is None:
            raise LtraceError(f"view {name} has no ground-truth albedo; the ceiling needs one")
        albedo = torch.as_tensor(gt.reshape(-1, 3)[s.pixel.numpy()], dtype=torch.float64)
        pairs = contributing_pairs(s.normals.double(), s.visibility().double(), grid)
        rgb = shade(light.double(), pairs, albedo[pairs.point] / math.pi).float()
        ours.append(rgb)
        seen.append(s.rgb)
        per_view.append(psnr(rgb[:, None].numpy(), s.rgb[:, None].numpy()))
    a, b = torch.cat(ours), torch.cat(seen)
    return {"psnr": psnr(a[:, None].numpy(), b[:, None].numpy()), "psnr_min_view": float(min(per_view)),
            "radiance_ratio": float((a.double().mean(0) / b.double().mean(0).clamp_min(1e-12)).mean()),
            "samples": int(a.shape[0]), "views": len(names)}


def write_results(out: Path, sections: dict[str, list[dict]], header: str) -> list[Path]:
    """Merge ``sections`` into ``out/results.json`` ({section: {"header", "rows"}}; a section run
    again replaces its old rows) and rewrite ``out/results.md`` (per section its header line and
    a table); returns the two paths."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    merged = json.loads(path.read_text()) if path.is_file() else {}
    merged.update({title: {"header": header, "rows": rows} for title, rows in sections.items()})
    path.write_text(json.dumps(merged, indent=1))
    lines = ["# ltrace bench factorize", ""]
    for title, sec in merged.items():
        rows = sec["rows"]
        if not rows:
            continue
        cols = list(dict.fromkeys(k for r in rows for k in r))
        lines += [f"## {title}", "", sec["header"], "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(_fmt(r.get(c, "")) for c in cols) + " |" for r in rows]
        lines.append("")
    (out / "results.md").write_text("\n".join(lines))
    return [out / "results.json", out / "results.md"]


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def speed_ratio(rows: list[dict], key: str = "s_per_iter") -> list[dict]:
    """``rows`` with ``ratio_vs_fastest`` = row[key] / min over rows of row[key]."""
    best = min(float(r[key]) for r in rows)
    return [{**r, "ratio_vs_fastest": float(r[key]) / best if best > 0 else np.inf} for r in rows]
