"""Evaluation: scores against closed forms, alignment, table layout, writers round-trip, plots."""

import json
import math

import numpy as np
import pytest

from ltcli.errors import LtraceError
from ltcli.evaluation import plots, scoring, tables
from ltcli.evaluation.records import Record
from ltcli.io.images import read_image, srgb_to_linear


def _lin(v):
    return srgb_to_linear(np.asarray(v, np.float64))


def _by(recs, table, metric):
    (r,) = [r for r in recs if r.table == table and r.metric == metric]
    return r


def test_constant_srgb_offset_gives_closed_form_psnr_on_the_foreground():
    h, w = 32, 40
    mask = np.zeros((h, w))
    mask[8:24, 10:30] = 1.0
    gt = scoring.composite(np.full((h, w, 3), _lin(0.5)), mask, np.ones(3))
    pred = scoring.composite(np.full((h, w, 3), _lin(0.55)), mask, np.ones(3))
    recs = scoring.image_set_records("s", "m", "novel_view", [pred, gt], [gt, gt], [mask, mask], lpips_net=None)
    # sRGB offset 0.05 on every foreground value: MSE 0.0025 -> 26.0206 dB; the second pair is identical (inf)
    psnr = _by(recs, "novel_view", "psnr")
    assert psnr.value == math.inf and psnr.n == 2
    one = scoring.image_set_records("s", "m", "novel_view", [pred], [gt], [mask], lpips_net=None)
    assert _by(one, "novel_view", "psnr").value == pytest.approx(10 * math.log10(1 / 0.0025), abs=1e-9)
    lp = _by(one, "novel_view", "lpips")
    assert lp.value is None and lp.note == "n/a: not requested"


def test_composite_is_alpha_blend_on_background():
    rgb = np.full((2, 2, 3), 0.8)
    alpha = np.array([[0.0, 1.0], [0.25, 0.5]])
    out = scoring.composite(rgb, alpha, np.array([1.0, 0.0, 0.5]))
    np.testing.assert_allclose(out[1, 0], 0.25 * 0.8 + 0.75 * np.array([1.0, 0.0, 0.5]))
    np.testing.assert_allclose(out[0, 1], 0.8)


def test_alignment_recovers_a_known_per_channel_scale():
    rng = np.random.default_rng(3)
    scale = np.array([2.0, 0.5, 1.25])
    gts = [rng.uniform(0.05, 0.7, (24, 24, 3)) for _ in range(3)]
    masks = [np.ones((24, 24)) for _ in range(3)]
    preds = [g / scale for g in gts]
    recs, aligned = scoring.raw_aligned_records("s", "m", "albedo", preds, gts, masks, lpips_net=None)
    for a, g in zip(aligned, gts):
        np.testing.assert_allclose(a, g, rtol=1e-12)
    assert _by(recs, "albedo_aligned", "psnr").value > 200.0          # exact up to float64 rounding
    assert _by(recs, "albedo_raw", "psnr").value < 20.0
    assert _by(recs, "albedo_aligned", "psnr").note == "scale=(2, 0.5, 1.25)"


def test_relight_records_align_each_probe_on_its_own():
    rng = np.random.default_rng(4)
    gts = {p: [rng.uniform(0.05, 0.6, (16, 16, 3)) for _ in range(2)] for p in ("city", "forest")}
    k = {"city": 2.0, "forest": 0.5}
    by_probe = {p: ([g * k[p] for g in gts[p]], gts[p], [None, None]) for p in gts}
    recs = scoring.relight_records("s", "m", by_probe, lpips_net=None)
    assert _by(recs, "relight_aligned:city", "psnr").note == "scale=(0.5, 0.5, 0.5)"
    assert _by(recs, "relight_aligned:forest", "psnr").note == "scale=(2, 2, 2)"
    assert _by(recs, "relight_aligned", "psnr").value > 200.0 and _by(recs, "relight_aligned", "psnr").n == 4
    raw = [_by(recs, f"relight_raw:{p}", "ssim").value for p in gts]
    assert _by(recs, "relight_raw", "ssim").value == pytest.approx(np.mean(raw))   # equal views per probe


def _records():
    rs = []
    for m, base in (("Ours, LT", 25.0), ("Ours, VI", 26.0)):
        for i, s in enumerate(("drums", "lego")):
            rs.append(Record(s, m, "novel_view", "psnr", base + i, n=8))
            rs.append(Record(s, m, "novel_view", "lpips", None, "n/a: no alexnet weights", 8))
    rs.append(Record("drums", "Ours, LT", "relight_aligned:city", "psnr", 22.5, "scale=(1, 1, 1)", 8))
    rs.append(Record("drums", "Ours, LT", "relight_aligned", "psnr", 22.0, "8 probes", 64))
    rs.append(Record("lego", "Ours, LT", "time", "visibility", 12.25))
    return rs


def test_pivot_methods_by_scenes_with_avg():
    methods, cols, cells = tables.pivot(_records(), "novel_view", "psnr")
    assert methods == ["Ours, LT", "Ours, VI"] and cols == ["drums", "lego", "Avg"]
    assert cells[("Ours, LT", "Avg")] == pytest.approx(25.5) and cells[("Ours, VI", "Avg")] == pytest.approx(26.5)
    _, _, lp = tables.pivot(_records(), "novel_view", "lpips")
    assert lp[("Ours, LT", "Avg")] is None
    partial = [r for r in _records() if not (r.scene == "lego" and r.method == "Ours, VI")]
    _, _, c = tables.pivot(partial, "novel_view", "psnr")
    assert c[("Ours, VI", "Avg")] is None and c[("Ours, LT", "Avg")] == pytest.approx(25.5)
    with pytest.raises(LtraceError, match="two records"):
        tables.pivot(_records() + [Record("drums", "Ours, LT", "novel_view", "psnr", 1.0)], "novel_view", "psnr")


def test_markdown_layout_like_the_supplementary():
    md = tables.to_markdown(_records())
    lines = md.splitlines()
    i = lines.index("## Novel view synthesis")
    assert lines[i + 2] == "**PSNR↑**"
    assert lines[i + 4] == "| Method | drums | lego | Avg |"
    assert lines[i + 6] == "| Ours, LT | 25.000 | 26.000 | 25.500 |"
    assert lines[i + 7] == "| Ours, VI | 26.000 | 27.000 | 26.500 |"
    assert "**LPIPS↓**" in md and "| Ours, LT | n/a | n/a | n/a |" in md and "no alexnet weights" in md
    # all-probe relighting before its per-probe table; time in seconds, lower better
    assert md.index("## Relighting (per-channel aligned)\n") < md.index("## Relighting (per-channel aligned) -- city")
    assert "**visibility (s)↓**" in md and "| Ours, LT | 12.2 | 12.2 |" in md   # one scene: Avg = it


def test_csv_and_json_round_trip_exactly(tmp_path):
    recs = _records() + [Record("lego", "Ours, LT", "novel_view", "ssim", math.inf), Record("a,b", 'q"m', "x", "y", 0.1)]
    tables.write_csv(tmp_path / "t.csv", recs)
    tables.write_json(tmp_path / "t.json", recs, {"machine": "test"})
    assert tables.read_csv(tmp_path / "t.csv") == recs
    assert tables.read_json(tmp_path / "t.json") == recs
    doc = json.loads((tmp_path / "t.json").read_text())
    assert doc["machine"] == "test" and len(doc["records"]) == len(recs)
    assert set(doc["records"][0]) == {"scene", "method", "table", "metric", "value", "note", "n"}
    (tmp_path / "bad.json").write_text('{"records": []}')
    with pytest.raises(LtraceError, match="not an ltrace evaluation JSON"):
        tables.read_json(tmp_path / "bad.json")


def test_report_of_two_scenes_averages_over_both(tmp_path):
    a = [Record("drums", "Ours, LT", "novel_view", "psnr", 24.0)]
    b = [Record("lego", "Ours, LT", "novel_view", "psnr", 30.0)]
    paths = tables.write_report(tmp_path, a + b, "two scenes")
    assert [p.name for p in paths] == ["tables.md", "tables.csv", "records.json"]
    assert "| Ours, LT | 24.000 | 30.000 | 27.000 |" in paths[0].read_text()
    assert tables.read_json(paths[2]) == tables.read_csv(paths[1]) == a + b


def test_pareto_front_on_known_points():
    t = [1.0, 2.0, 3.0, 4.0, 2.0]
    v = [20.0, 25.0, 24.0, 30.0, 25.0]                   # 3 s / 24 dB is dominated; the two at 2 s tie
    assert plots.pareto_front(t, v) == [0, 1, 4, 3]
    assert plots.pareto_front(t, [-x for x in v], higher_is_better=False) == [0, 1, 4, 3]
    assert plots.pareto_front([1.0, 1.0], [5.0, 6.0]) == [1]


def test_plots_write_pngs(tmp_path):
    front = plots.pareto_plot(tmp_path / "p.png", ["LT@20", "LT@80", "VI"], [1.0, 4.0, 40.0], [30.0, 31.0, 30.5],
                              "relit PSNR (dB)")
    assert front == [0, 1]
    plots.curve_plot(tmp_path / "c.png", {"LT": ([1, 2, 3], [20, 24, 25]), "VI": ([5, 10], [21, 26])})
    for name in ("p.png", "c.png"):
        img = read_image(tmp_path / name)
        assert img.shape[0] > 200 and img.shape[1] > 300 and img.std() > 0.01
    with pytest.raises(LtraceError):
        plots.pareto_plot(tmp_path / "x.png", ["a"], [0.0], [1.0], "v")
