"""Loss curves as a PNG, drawn with Pillow (already in the venv; no plotting stack needed).

Left panel: training loss and its pose term per step (log scale, moving average of 50 steps).
Right panel: validation translation error (cm, mean and median) and rotation error (deg / 10, mean)
per evaluation.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from PIL import Image, ImageDraw

W, H, PAD = 520, 360, 48


def _read(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _smooth(v: list[float], n: int = 50) -> list[float]:
    out, acc = [], 0.0
    for i, x in enumerate(v):
        acc += x
        if i >= n:
            acc -= v[i - n]
        out.append(acc / min(i + 1, n))
    return out


def _panel(draw: ImageDraw.ImageDraw, x0: int, title: str, series: list[tuple[str, list[float], list[float], tuple]],
           log: bool) -> None:
    box = (x0 + PAD, PAD, x0 + W - 16, H - PAD)
    draw.rectangle(box, outline=(0, 0, 0))
    draw.text((x0 + PAD, 16), title, fill=(0, 0, 0))
    pts = [(x, y) for _, xs, ys, _ in series for x, y in zip(xs, ys) if math.isfinite(y) and (y > 0 or not log)]
    if not pts:
        return
    f = (lambda y: math.log10(y)) if log else (lambda y: y)
    xmin, xmax = min(p[0] for p in pts), max(p[0] for p in pts)
    ymin, ymax = min(f(p[1]) for p in pts), max(f(p[1]) for p in pts)
    xmax = xmax if xmax > xmin else xmin + 1
    ymax = ymax if ymax > ymin else ymin + 1e-6

    def tx(x: float) -> float:
        return box[0] + (x - xmin) / (xmax - xmin) * (box[2] - box[0])

    def ty(y: float) -> float:
        return box[3] - (f(y) - ymin) / (ymax - ymin) * (box[3] - box[1])

    for i, (name, xs, ys, color) in enumerate(series):
        line = [(tx(x), ty(y)) for x, y in zip(xs, ys) if math.isfinite(y) and (y > 0 or not log)]
        if len(line) > 1:
            draw.line(line, fill=color, width=2)
        elif line:
            draw.ellipse([line[0][0] - 2, line[0][1] - 2, line[0][0] + 2, line[0][1] + 2], fill=color)
        draw.text((box[2] - 170, box[1] + 6 + 14 * i), name, fill=color)
    lab = (lambda v: f"{10 ** v:.3g}") if log else (lambda v: f"{v:.3g}")
    draw.text((x0 + 2, box[1]), lab(ymax), fill=(0, 0, 0))
    draw.text((x0 + 2, box[3] - 10), lab(ymin), fill=(0, 0, 0))
    draw.text((box[0], box[3] + 6), f"step {xmin:.0f}", fill=(0, 0, 0))
    draw.text((box[2] - 70, box[3] + 6), f"step {xmax:.0f}", fill=(0, 0, 0))


def plot_curves(metrics_csv: Path, val_csv: Path, out_png: Path) -> None:
    m = _read(Path(metrics_csv))
    v = _read(Path(val_csv))
    img = Image.new("RGB", (2 * W, H), (255, 255, 255))
    d = ImageDraw.Draw(img)
    steps = [float(r["step"]) for r in m]
    _panel(d, 0, "training loss (moving average 50, log)", [
        ("total", steps, _smooth([float(r["loss"]) for r in m]), (200, 30, 30)),
        ("pose (eps MSE)", steps, _smooth([float(r["pose"]) for r in m]), (30, 30, 200)),
    ], log=True)
    vs = [float(r["step"]) for r in v]
    _panel(d, W, "validation", [
        ("translation cm (mean)", vs, [float(r["trans_cm_mean"]) for r in v], (30, 140, 30)),
        ("translation cm (median)", vs, [float(r["trans_cm_median"]) for r in v], (120, 200, 60)),
        ("rotation deg / 10", vs, [float(r["rot_deg_mean"]) / 10.0 for r in v], (140, 30, 140)),
    ], log=False)
    tmp = Path(out_png).with_suffix(".tmp.png")
    img.save(tmp)
    tmp.replace(out_png)
