"""``OUT/report.html``: one self-contained page (images inlined) a person can look at.

The satellite image with every estimated camera (a dot and a heading tick, coloured by the part of
the submodel that placed it; grey for cross-view fallbacks) and, when known, the true cameras (black
crosses, joined to their estimates); the evaluation tables and the error CDF; the run's config and
timings.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from satsfm.geo.raster import GeoRaster
from satsfm.io.jsonfile import read_json_object
from satsfm.io.site import load_site

MAX_MAP_PX = 1600


def _png_data_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _map_png(site_dir: Path, cameras: dict) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    site = load_site(site_dir, require_rasters=True)
    raster = GeoRaster(site.raster_paths[0])
    step = max(1, int(np.ceil(max(raster.width, raster.height) / MAX_MAP_PX)))
    rgb = raster.read_rgb()[::step, ::step]
    fig, ax = plt.subplots(figsize=(9, 9 * rgb.shape[0] / rgb.shape[1]), dpi=100)
    ax.imshow(rgb, extent=(0, raster.width, raster.height, 0))
    features = cameras["features"]
    truth = site.reference_extrinsics()
    props = [f["properties"] for f in features]
    lon, lat = np.array([f["geometry"]["coordinates"] for f in features], float).reshape(-1, 2).T
    col, row = (np.asarray(v, float) for v in raster.pixel_from_lat_lon(lat, lon))
    heading = np.radians([p["heading_deg"] for p in props])
    parts = sorted({p["part"] for p in props if p["part"] is not None})
    colours = {p: plt.cm.tab10(k % 10) for k, p in enumerate(parts)}
    colour = [colours.get(p["part"], (0.6, 0.6, 0.6, 1.0)) for p in props]
    ticks = np.stack([np.c_[col, row], np.c_[col + 12 * np.sin(heading), row - 12 * np.cos(heading)]], axis=1)
    ax.add_collection(LineCollection(list(ticks), colors=colour, linewidths=1))
    ax.scatter(col, row, s=9, c=colour, zorder=3)
    known = [i for i, p in enumerate(props) if p["stem"] in truth]
    if known:
        true_lat, true_lon = np.array([(truth[props[i]["stem"]].lat_deg, truth[props[i]["stem"]].lon_deg)
                                       for i in known]).T  # fmt: skip
        tc, tr = (np.asarray(v, float) for v in raster.pixel_from_lat_lon(true_lat, true_lon))
        ax.plot(tc, tr, "x", color="black", ms=4, ls="none")
        joins = np.stack([np.c_[col[known], row[known]], np.c_[tc, tr]], axis=1)
        ax.add_collection(LineCollection(list(joins), colors="black", linewidths=0.4, alpha=0.6))
    for p in parts:
        ax.plot([], [], "o", color=colours[p], label=f"part {p}")
    ax.plot([], [], "o", color=(0.6, 0.6, 0.6), label="cross-view fallback")
    ax.plot([], [], "x", color="black", label="ground truth")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_xlim(0, raster.width)
    ax.set_ylim(raster.height, 0)
    ax.set_title(f"{site.name}: {len(features)} cameras on {raster.path.name}")
    ax.axis("off")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    plt.close(fig)
    return buffer.getvalue()


def _cells(row: str, tag: str) -> str:
    return "".join(f"<{tag}>{html.escape(c.strip())}</{tag}>" for c in row.strip("|").split("|"))


def _markdown_to_html(text: str) -> str:
    """The evaluation's tables.md (headings, pipe tables, paragraphs) as HTML."""
    out: list[str] = []
    rows: list[str] = []

    def flush() -> None:
        if rows:
            head, *body = [r for r in rows if not set(r.replace("|", "").strip()) <= {"-"}]
            body_html = "".join(f"<tr>{_cells(r, 'td')}</tr>" for r in body)
            out.append(f"<table><tr>{_cells(head, 'th')}</tr>{body_html}</table>")
            rows.clear()

    for line in text.splitlines():
        if line.startswith("|"):
            rows.append(line)
            continue
        flush()
        if line.startswith("# "):
            out.append(f"<h2>{html.escape(line[2:])}</h2>")
        elif line.strip():
            out.append(f"<p>{html.escape(line)}</p>")
    flush()
    return "\n".join(out)


def write_report(out_dir: str | Path, site_dir: str | Path) -> Path:
    out_dir = Path(out_dir)
    cameras = read_json_object(out_dir / "export" / "cameras.geojson")
    camera_map = _png_data_uri(_map_png(Path(site_dir), cameras))
    sections = [f'<h2>Cameras</h2><img alt="cameras on the satellite image" src="{camera_map}">']
    alignment = out_dir / "aligned" / "alignment.json"
    if alignment.exists() and read_json_object(alignment).get("simulation"):
        sections.insert(0, '<p class="simulation">SIMULATION: the cross-view hypotheses of this run were drawn from '
                        "the truth (the simulated backend). Nothing here is a localization result.</p>")  # fmt: skip
    eval_dir = out_dir / "eval"
    if (eval_dir / "tables.md").exists():
        sections.append(_markdown_to_html((eval_dir / "tables.md").read_text()))
        sections.append(
            f'<h2>Error CDF</h2><img alt="error CDF" src="{_png_data_uri((eval_dir / "cdf.png").read_bytes())}">'
        )
    statuses: dict[str, int] = {}
    for f in cameras["features"]:
        key = f["properties"]["status"].split(":")[0]
        statuses[key] = statuses.get(key, 0) + 1
    sections.append(
        "<h2>Images</h2><p>" + ", ".join(f"{n} {html.escape(s)}" for s, n in sorted(statuses.items())) + "</p>"
    )
    if (out_dir / "summary.json").exists():
        text = json.dumps(read_json_object(out_dir / "summary.json"), indent=2)
        sections.append(f"<h2>summary.json</h2><pre>{html.escape(text)}</pre>")
    if (out_dir / "config.toml").exists():
        sections.append(f"<h2>config.toml</h2><pre>{html.escape((out_dir / 'config.toml').read_text())}</pre>")
    page = ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>satsfm report</title><style>"
            "body{font-family:sans-serif;max-width:1000px;margin:auto}img{max-width:100%}"
            "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}"
            "pre{background:#f4f4f4;padding:6px;overflow-x:auto}"
            ".simulation{background:#b00020;color:#fff;font-weight:bold;padding:8px}</style></head><body>"
            f"<h1>satsfm report: {html.escape(Path(site_dir).name)}</h1>" + "\n".join(sections)
            + "</body></html>")  # fmt: skip
    path = out_dir / "report.html"
    path.write_text(page)
    return path
