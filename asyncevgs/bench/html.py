"""OUT/report.html: the bench's tables and, per scene, pictures; its images go to OUT/report_files/.

Per scene: GT | blurred input | each method on one test view (the first one ``asyncevgs eval``
rendered, ``RUN/train/eval/<view>.png``, at the training resolution), the same crop of each zoomed
(the window of the GT view with the most gradient energy), E2V frames beside the simulator's GT event
frames nearest in time (event clock), and the training loss per step of each method
(``RUN/train/log.jsonl``; for ``ours`` and its ablations Stage 1's log first). The blurred input is
the training frame whose GT camera centre is nearest the test view's (test views come from another
pass, so no training frame shows the same view). A PSNR-vs-step curve is drawn only where the logs
record a PSNR; where they do not the report says so. The page links no outside resource.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

import numpy as np

ZOOM = 3  # crop magnification (nearest neighbour)
N_EVENT_PAIRS = 4  # E2V / GT event frame pairs per scene


def _png(path: Path, img: np.ndarray) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(img)).save(path, format="PNG")


def _u8(img: np.ndarray) -> np.ndarray:
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def _load_rgb(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def crop_box(gray: np.ndarray, frac: float = 1 / 3) -> tuple[int, int, int, int]:
    """(y0, x0, h, w): the window of ``frac`` of each side with the most gradient energy."""
    H, W = gray.shape
    h, w = max(1, int(H * frac)), max(1, int(W * frac))
    gy, gx = np.gradient(gray.astype(np.float64))
    e = np.pad(np.cumsum(np.cumsum(gx**2 + gy**2, 0), 1), ((1, 0), (1, 0)))
    sums = e[h:, w:] - e[:-h, w:] - e[h:, :-w] + e[:-h, :-w]
    y0, x0 = np.unravel_index(int(np.argmax(sums)), sums.shape)
    return int(y0), int(x0), h, w


def _boxed(img: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    y0, x0, h, w = box
    out = img.copy()
    red = np.array([255, 0, 0], np.uint8)
    out[y0, x0 : x0 + w] = out[y0 + h - 1, x0 : x0 + w] = red
    out[y0 : y0 + h, x0] = out[y0 : y0 + h, x0 + w - 1] = red
    return out


def _zoom(img: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    y0, x0, h, w = box
    return np.repeat(np.repeat(img[y0 : y0 + h, x0 : x0 + w], ZOOM, 0), ZOOM, 1)


def _centre(camera_from_world: Any) -> np.ndarray:
    T = np.asarray(camera_from_world, np.float64)
    return -T[:3, :3].T @ T[:3, 3]


def _log(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue  # a line cut by a kill
    return out


def training_curves(run: Path) -> list[dict]:
    """The log records of a run folder's training in step order (Stage 1's first, then steps offset)."""
    first = _log(run / "train" / "stage1" / "log.jsonl")
    offset = first[-1]["step"] if first else 0
    return first + [r | {"step": r["step"] + offset} for r in _log(run / "train" / "log.jsonl")]


def _plot(path: Path, curves: dict[str, list[tuple[int, float]]], ylabel: str, log_y: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    for name, pts in curves.items():
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], label=name, lw=1.2)
    ax.set_xlabel("step")
    ax.set_ylabel(ylabel)
    if log_y:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    plt.close(fig)


def _figure(src: str, caption: str, plot: bool = False) -> str:
    cls = ' class="plot"' if plot else ""
    return (
        f'<figure><img{cls} src="{html.escape(src)}" alt="{html.escape(caption)}">'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )


def scene_section(files: Path, rel: str, scene: dict[str, Any], runs: dict[str, dict]) -> str:
    """The HTML of one scene; its images are written under ``files`` (linked as ``rel/...``)."""
    from asyncevgs.scene import load_scene
    from asyncevgs.train.views import load_image

    name, root = scene["name"], Path(scene["path"])
    parts = [f"<h2>{html.escape(name)}</h2>", f"<p>{html.escape(str(root))}</p>"]
    done = [(m, r) for m, r in runs.items() if r.get("metrics") and r.get("test_views")]
    failed = [f"{m}: {r['error']}" for m, r in runs.items() if r.get("error")]
    if failed:
        parts.append("<ul>" + "".join(f"<li>{html.escape(f)}</li>" for f in failed) + "</ul>")
    cams = load_scene(root).gt_cameras or []  # gt/cameras.json (simulated scenes), else nothing to compare with
    done = done if cams else []  # no GT test view to show
    if done:
        view, factor = done[0][1]["test_views"][0], int(done[0][1].get("downscale") or 1)
        test = next(f for f in cams if f["name"] == view)
        gt = _u8(load_image(root / test["file"], factor))
        train = [f for f in cams if f.get("camera") == "rgb" and str(f.get("file", "")).startswith("rgb/")]
        blurred = None
        if train:
            near = min(
                train, key=lambda f: float(np.linalg.norm(_centre(f["camera_from_world"]) - _centre(test["camera_from_world"])))
            )
            blurred = (near["name"], _u8(load_image(root / near["file"], factor)))
        box = crop_box(gt.mean(-1))
        tiles = [("GT " + view, gt)] + ([(f"blurred input {blurred[0]} (nearest camera)", blurred[1])] if blurred else [])
        for m, r in done:
            p = Path(r["run"]) / "train" / "eval" / f"{view.replace('/', '_')}.png"
            if p.is_file():
                tiles.append((f"{m} ({r['metrics']['psnr']:.2f} dB)", _load_rgb(p)))
        row, crops = [], []
        for i, (caption, img) in enumerate(tiles):
            _png(files / name / f"view_{i}.png", _boxed(img, box) if img.shape == gt.shape else img)
            row.append(_figure(f"{rel}/{name}/view_{i}.png", caption))
            if img.shape == gt.shape:
                _png(files / name / f"crop_{i}.png", _zoom(img, box))
                crops.append(_figure(f"{rel}/{name}/crop_{i}.png", f"{caption}, crop x{ZOOM}"))
        parts += [
            f"<h3>Test view {html.escape(view)}</h3>",
            '<div class="row">' + "".join(row) + "</div>",
            '<div class="row">' + "".join(crops) + "</div>",
        ]
    parts += _event_frames(files, rel, name, root, cams, runs)
    parts += _curves(files, rel, name, runs)
    return "\n".join(parts)


def _event_frames(files: Path, rel: str, name: str, root: Path, cams: list[dict], runs: dict[str, dict]) -> list[str]:
    from PIL import Image

    e2v = next((Path(r["run"]) / "e2v" for r in runs.values() if (Path(r["run"]) / "e2v" / "frames.json").is_file()), None)
    gt_ev = sorted((f for f in cams if f.get("camera") == "event" and "t_us" in f), key=lambda f: f["t_us"])
    if e2v is None or not gt_ev:
        why = "no E2V frames" if e2v is None else "the scene has no GT event frames (gt/event_frames/)"
        return [f"<h3>E2V frames</h3><p>not shown: {why}.</p>"]
    frames = json.loads((e2v / "frames.json").read_text())["frames"]
    ts = np.array([f["t_us"] for f in frames], np.int64)
    inside = [f for f in gt_ev if ts[0] <= f["t_us"] <= ts[-1]] or gt_ev
    pick = [inside[int(i)] for i in np.linspace(0, len(inside) - 1, min(N_EVENT_PAIRS, len(inside))).round()]
    out = []
    for k, g in enumerate(pick):
        e = frames[int(np.argmin(np.abs(ts - g["t_us"])))]
        with Image.open(root / g["file"]) as im:  # 16-bit linear intensity -> display
            lin = np.asarray(im, dtype=np.float64) / (65535.0 if im.mode.startswith("I") else 255.0)
        _png(files / name / f"event_gt_{k}.png", _u8(lin ** (1 / 2.2)))
        _png(files / name / f"event_e2v_{k}.png", np.asarray(Image.open(e2v / e["file"]).convert("L")))
        out.append(
            '<div class="pair">'
            + _figure(f"{rel}/{name}/event_gt_{k}.png", f"GT event frame t={g['t_us']} us")
            + _figure(f"{rel}/{name}/event_e2v_{k}.png", f"E2V t={e['t_us']} us ({(e['t_us'] - g['t_us']) / 1000:+.1f} ms)")
            + "</div>"
        )
    return ["<h3>E2V frames beside GT event frames (nearest in time)</h3>", '<div class="row">' + "".join(out) + "</div>"]


def _curves(files: Path, rel: str, name: str, runs: dict[str, dict]) -> list[str]:
    logs = {m: training_curves(Path(r["run"])) for m, r in runs.items()}
    logs = {m: recs for m, recs in logs.items() if recs}
    if not logs:
        return ["<h3>Training</h3><p>no training logs.</p>"]
    loss = {m: [(r["step"], r["loss"]) for r in recs if "loss" in r] for m, recs in logs.items()}
    _plot(files / name / "loss.png", loss, "training loss", log_y=True)
    figs = [_figure(f"{rel}/{name}/loss.png", "training loss per step (ours: Stage 1, then Stage 2)", plot=True)]
    psnr = {m: [(r["step"], r["psnr"]) for r in recs if r.get("psnr") is not None] for m, recs in logs.items()}
    note = []
    if any(psnr.values()):
        _plot(files / name / "psnr.png", psnr, "PSNR (dB)", log_y=False)
        figs.append(_figure(f"{rel}/{name}/psnr.png", "PSNR per step", plot=True))
    else:
        note = [
            "<p>No PSNR-vs-step plot: the training logs (train/log.jsonl) record losses, Gaussian counts and "
            "learning rates per step but no PSNR, and no per-step test renders are kept; the final PSNR is in "
            "the tables.</p>"
        ]
    return ["<h3>Training</h3>", '<div class="row">' + "".join(figs) + "</div>"] + note


CSS = """body{font-family:sans-serif;margin:1.5em;max-width:1500px}table{border-collapse:collapse;margin:.5em 0 1.5em}
td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}td:first-child,th:first-child{text-align:left}
.row{display:flex;flex-wrap:wrap;gap:10px;margin-bottom:10px}.pair{display:flex;gap:4px;border:1px solid #ddd;padding:3px}
figure{margin:0}figure img{image-rendering:pixelated;width:240px;height:auto}figure img.plot{width:600px}
figcaption{font-size:12px;color:#333;max-width:240px}"""


# a browser states whether every image loaded (a headless browser's --dump-dom shows it: tests, CI)
IMAGE_CHECK = """<p id="image-check">images not checked (no script)</p><script>
window.addEventListener("load", () => {
  const bad = [...document.images].filter(i => !i.complete || i.naturalWidth === 0).map(i => i.getAttribute("src"));
  document.getElementById("image-check").textContent = bad.length ? "missing images: " + bad.join(", ")
    : "all " + document.images.length + " images loaded";
});
</script>"""


def table_html(table: dict[str, Any]) -> str:
    from asyncevgs.bench.tables import grid

    head, rows, errors = grid(table)
    out = [f"<h3>{html.escape(table['title'])}</h3><table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"]
    for r in rows:
        out.append(
            "<tr>" + "".join(f"<td>{'<b>' if b else ''}{html.escape(t)}{'</b>' if b else ''}</td>" for t, b in r) + "</tr>"
        )
    out.append("</table>")
    if errors:
        out.append("<ul>" + "".join(f"<li>{html.escape(e)}</li>" for e in errors) + "</ul>")
    return "\n".join(out)


def write_html(out: Path, report: dict[str, Any]) -> Path:
    """OUT/report.html and OUT/report_files/ (built aside, then swapped in whole)."""
    from asyncevgs.bench.tables import INTRO, ORDER
    from asyncevgs.fileio import atomic_path, staged_folder

    body = ["<h1>asyncevgs bench</h1>", f"<p>{html.escape(INTRO)}</p>"]
    body += [table_html(report["tables"][k]) for k in ORDER if report["tables"].get(k)]
    with staged_folder(out / "report_files") as tmp:
        for s in report["scenes"]:
            body.append(scene_section(tmp, "report_files", s, report["runs"].get(s["name"], {})))
    page = (
        '<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>asyncevgs bench</title>'
        f"<style>{CSS}</style></head><body>\n" + "\n".join(body) + f"\n{IMAGE_CHECK}\n</body></html>\n"
    )
    with atomic_path(out / "report.html") as tmp_html:
        tmp_html.write_text(page)
    return out / "report.html"
