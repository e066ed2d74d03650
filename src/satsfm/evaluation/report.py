"""``OUT/report.html``: one self-contained page a person explores, with nothing to fetch at view time.

- A zoomable map (Leaflet 1.9.4, vendored in ``assets/`` with its BSD-2 licence and inlined): the
  satellite image (a blank canvas for a site without one) with every camera as a dot and a heading
  tick, coloured by the part of the submodel that placed it (grey: a cross-view fallback), each marker's
  element carrying ``data-stem``; the true cameras, when the site has them, as black crosses joined to
  their estimates. Clicking a camera shows
  its thumbnail, status, confidence, part, error (when known) and its top-K hypotheses.
- The paper's tables and the error CDF, from ``eval/summaries.json`` (when the run was evaluated).
- The consensus per submodel as pictures: where each part put its images and where their top-1
  hypotheses are, with each part's confidence and whether it was split off.
- Every part of every submodel with why it was or was not trusted (``aligned/alignment.json``) and the
  images its hypotheses' backing moved into it, the unreliable submodels' weighed placements, and every
  image in a table: its full status (which evidence placed it), confidence, part, error (when known) and
  how the cross-view stage matched it.
- The run's timings and its resolved settings.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
from collections import Counter
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from satsfm.crossview.hypotheses import read_hypotheses
from satsfm.evaluation.figures import pyplot
from satsfm.geo.enu import LocalEnu
from satsfm.geo.raster import GeoRaster
from satsfm.io.jsonfile import read_json_object
from satsfm.io.site import load_site

MAX_MAP_PX = 2048
THUMBNAIL_PX = 200
PART_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf",
                "#bcbd22", "#7f7f7f")  # fmt: skip
FALLBACK_COLOUR = "#9e9e9e"


def _data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def _jpeg(rgb: np.ndarray, quality: int = 85) -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buffer, "JPEG", quality=quality)
    return buffer.getvalue()


def _asset(name: str) -> str:
    return resources.files("satsfm.evaluation").joinpath("assets").joinpath(name).read_text(encoding="utf-8")


def _thumbnail(path: Path) -> str | None:
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.thumbnail((THUMBNAIL_PX, THUMBNAIL_PX))
            return _data_uri(_jpeg(np.asarray(im.convert("RGB")), 80), "image/jpeg")
    except OSError:
        return None


CANVAS_PX_PER_M = 2.0
CANVAS_MARGIN_M = 20.0


def _map_data(out_dir: Path, site_dir: Path) -> dict[str, Any]:
    """What the map draws, in the pixels of the site's first raster (row down): its image, the cameras,
    their hypotheses and the truth. A site without a raster gets a blank canvas of the cameras' extent in
    ENU metres (``CANVAS_PX_PER_M``, ``CANVAS_MARGIN_M`` about them)."""
    site = load_site(site_dir)
    features = read_json_object(out_dir / "export" / "cameras.geojson")["features"]
    hyp_path = out_dir / "crossview" / "hypotheses.json"
    hyps = read_hypotheses(hyp_path) if hyp_path.exists() else None
    truth = site.reference_extrinsics()
    if site.raster_paths:
        raster = GeoRaster(site.raster_paths[0])
        step = max(1, int(np.ceil(max(raster.width, raster.height) / MAX_MAP_PX)))
        image = _data_uri(_jpeg(raster.read_rgb()[::step, ::step]), "image/jpeg")
        frame = hyps.frame if hyps is not None else LocalEnu(*raster.center_lat_lon)
        width, height, name = raster.width, raster.height, raster.path.name
        px_per_m = 1.0 / float(np.mean(raster.gsd_m))

        def pixel(lat: float, lon: float) -> list[float]:
            col, row = raster.pixel_from_lat_lon(lat, lon)
            return [round(float(col), 2), round(float(row), 2)]
    else:
        lonlat = np.array([f["geometry"]["coordinates"] for f in features]).reshape(-1, 2)
        frame = hyps.frame if hyps is not None else LocalEnu.from_mean(lonlat[:, 1], lonlat[:, 0])
        lat = np.concatenate([lonlat[:, 1], [r.lat_deg for r in truth.values()]])
        lon = np.concatenate([lonlat[:, 0], [r.lon_deg for r in truth.values()]])
        enu = frame.enu_from_lla(lat, lon, np.zeros(len(lat))).reshape(-1, 3)
        east0, north1 = enu[:, 0].min() - CANVAS_MARGIN_M, enu[:, 1].max() + CANVAS_MARGIN_M
        px_per_m = CANVAS_PX_PER_M
        width = int(np.ceil((enu[:, 0].max() + CANVAS_MARGIN_M - east0) * px_per_m))
        height = int(np.ceil((north1 - enu[:, 1].min() + CANVAS_MARGIN_M) * px_per_m))
        image = _data_uri(_jpeg(np.full((8, 8, 3), 235, np.uint8)), "image/jpeg")
        name = "a blank canvas (the site has no satellite raster), ENU metres"

        def pixel(lat: float, lon: float) -> list[float]:
            east, north, _ = frame.enu_from_lla(lat, lon, 0.0)
            return [round(float((east - east0) * px_per_m), 2), round(float((north1 - north) * px_per_m), 2)]

    parts = sorted({f["properties"]["part"] for f in features if f["properties"]["part"] is not None})
    colours = {p: PART_COLOURS[k % len(PART_COLOURS)] for k, p in enumerate(parts)}
    images = {p.stem: p for p in site.image_paths}
    cameras = []
    for f in features:
        prop = f["properties"]
        lon, lat = f["geometry"]["coordinates"]
        stem = prop["stem"]
        camera: dict[str, Any] = {
            "stem": stem, "px": pixel(lat, lon), "heading_deg": prop["heading_deg"], "pitch_deg": prop["pitch_deg"],
            "status": prop["status"], "confidence": prop["confidence"], "submodel": prop["submodel"],
            "part": prop["part"], "colour": colours.get(prop["part"], FALLBACK_COLOUR),
            "thumbnail": _thumbnail(images[stem]) if stem in images else None, "hypotheses": [],
        }  # fmt: skip
        ref = truth.get(stem)
        if ref is not None:
            camera["truth_px"] = pixel(ref.lat_deg, ref.lon_deg)
            east, north, _ = frame.enu_from_lla(ref.lat_deg, ref.lon_deg, 0.0)
            camera["error_m"] = round(float(np.hypot(prop["east_m"] - east, prop["north_m"] - north)), 2)
        if hyps is not None and stem in hyps.images:
            camera["matched"] = hyps.images[stem].status
            for h in hyps.images[stem].hypotheses:
                entry = {"east_m": round(h.east_m, 2), "north_m": round(h.north_m, 2),
                         "heading_deg": None if h.heading_deg is None else round(h.heading_deg, 1),
                         "score": round(h.score, 4),
                         "cell": h.cell_id}  # fmt: skip
                if ref is not None:
                    entry["error_m"] = round(float(np.hypot(h.east_m - east, h.north_m - north)), 2)
                camera["hypotheses"].append(entry)
        cameras.append(camera)
    return {"image": image, "width": width, "height": height, "px_per_m": px_per_m, "cameras": cameras,
            "legend": [[f"part {p}", c] for p, c in colours.items()] + [["cross-view fallback", FALLBACK_COLOUR]],
            "raster": name}  # fmt: skip


def _table(header: list[str], rows: list[list[Any]], table_id: str = "") -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_cell(c))}</td>" for c in row) + "</tr>" for row in rows)
    attribute = f' id="{table_id}"' if table_id else ""
    return f"<table{attribute}><tr>{head}</tr>{body}</table>"


def _parts_section(alignment: dict) -> str:
    """Every part of every submodel with its reason and the images its hypotheses' backing moved into it from
    another part, and the unreliable submodels' weighed placements."""
    rows = [[p["submodel"], p["part"], len(p["images"]), p["reason"], p["confidence"],
             None if p["similarity"] is None else round(p["similarity"]["scale"], 3),
             ", ".join(p.get("reassigned", [])) or None]
            for p in alignment.get("parts", [])]  # fmt: skip
    columns = ["submodel", "part", "images", "reason", "confidence", "scale", "moved in by their hypotheses"]
    out = "<h2>Parts</h2>" + _table(columns, rows, "parts")
    decisions = alignment.get("decisions", [])
    if decisions:
        items = "".join(f"<li>submodel {d['submodel']}: {len(d['placements'])} placement(s) weighed; "
                        f"{html.escape(d['reason'])}</li>" for d in decisions)  # fmt: skip
        out += f"<p>Unreliable submodels weighed against the reliable parts' cameras:</p><ul>{items}</ul>"
    return out


def _images_section(cameras: list[dict]) -> str:
    """Counts by status and every image's status, confidence, part, error (when known) and how the cross-view
    stage matched it (its camera, gravity and height: the hypotheses' status)."""
    kinds = Counter(camera["status"].split(":")[0] for camera in cameras)
    counts = ", ".join(f"{n} {html.escape(k)}" for k, n in sorted(kinds.items()))
    ordered = sorted(cameras, key=lambda c: (c["status"].split(":")[0], c["stem"]))
    rows = [[c["stem"], c["status"], c["confidence"], c["part"], c.get("error_m"), c.get("matched")] for c in ordered]
    table = _table(["image", "status", "confidence", "part", "error m", "cross-view stage"], rows, "images")
    return f"<h2>Images</h2><p>{counts}</p>{table}"


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    return f"{value:.2f}" if isinstance(value, float) else str(value)


def _tables(s: dict) -> str:
    """The paper's Table 2 and Table 3 and the challenge metric, from ``eval/summaries.json``."""
    m, h, im = s["median_error_m"], s["median_heading_error_deg"], s["images"]
    table2 = _table(["variant", "position (m)", "heading (deg)"], [
        ["Ours (top-1 cross-view)", m["ours"], h["ours"]], ["+Robust (consensus)", m["robust"], h["robust"]],
        [f"+Fail.Det. ({im['faildet']} images)", m["faildet"], h["faildet"]]])  # fmt: skip
    scale = s["scale"]
    table3 = _table(
        ["input", "SfM registered", "valid sat/gnd", "sat/gnd (valid) m", "aligned SfM (valid) m",
         "aligned SfM (all) m", "scale aligned", "scale unaligned"],
        [[im["input"], im["sfm_registered"], im["valid_satgnd"], m["satgnd_valid"], m["sfm_valid"], m["sfm_all"],
          None if scale["aligned"] is None else round(scale["aligned"], 3),
          None if scale["unaligned"] is None else round(scale["unaligned"], 3)]])  # fmt: skip
    sub = s["submodels"]
    metric = (f"WRIVA-CVGL metric of the submission ({im['submitted']} images): P90 {_cell(s['p90_error_m'])} m, "
              f"heading P90 {_cell(s['p90_heading_error_deg'])} deg, within 5 m "
              f"{100 * s['fraction_within_5m']:.1f}% (top-1: {100 * (s['fraction_within_5m_ours'] or 0):.1f}%); "
              f"baseline P90 {_cell(s['baseline']['p90_error_m'])} m. Submodels: {sub['sfm']} from SfM, "
              f"{sub['after_split']} after splits, {sub['merged']} merged, "
              f"{sub['unreliable']} unreliable.")  # fmt: skip
    return (f"<h2>Table 2: median error per image</h2>{table2}<h2>Table 3: SfM and alignment</h2>{table3}"
            f"<p>{html.escape(metric)}</p>")  # fmt: skip


def _consensus_png(out_dir: Path, cameras: list[dict]) -> bytes | None:
    """Per submodel: where each part put its images (dots, by part) and their top-1 hypotheses (grey
    crosses, joined), titled with its confidence and what became of it."""
    alignment_path = out_dir / "aligned" / "alignment.json"
    plt = pyplot()
    if not alignment_path.exists() or plt is None:
        return None

    parts = read_json_object(alignment_path)["parts"]
    by_stem = {c["stem"]: c for c in cameras}
    geo = {f["properties"]["stem"]: f["properties"] for f in read_json_object(out_dir / "export" / "cameras.geojson")
           ["features"]}  # fmt: skip
    submodels = sorted({p["submodel"] for p in parts})
    if not submodels:
        return None
    cols = min(3, len(submodels))
    rows = int(np.ceil(len(submodels) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.0 * rows), squeeze=False)
    for ax, sub in zip(axes.ravel(), submodels, strict=False):
        title = []
        for part in (p for p in parts if p["submodel"] == sub):
            colour = by_stem[part["images"][0]]["colour"] if part["images"] and part["images"][0] in by_stem else "k"
            for stem in part["images"]:
                g, c = geo.get(stem), by_stem.get(stem)
                if g is None or c is None or not c["hypotheses"]:
                    continue
                top = c["hypotheses"][0]
                ax.plot([g["east_m"], top["east_m"]], [g["north_m"], top["north_m"]], color="#bbbbbb", lw=0.6)
                ax.plot(top["east_m"], top["north_m"], "x", color="#777777", ms=4)
                ax.plot(g["east_m"], g["north_m"], "o", color=c["colour"] if c["part"] else colour, ms=4)
            title.append(f"{part['part']}: {len(part['images'])} img, conf {part['confidence']:.2f}"
                         f"{'' if part['reason'] == 'ok' else ' (' + part['reason'][:28] + ')'}")  # fmt: skip
        ax.set_title("\n".join([f"submodel {sub}", *title[:4]]), fontsize=7)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=6)
    for ax in axes.ravel()[len(submodels) :]:
        ax.axis("off")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    return buffer.getvalue()


_SCRIPT = """
const data = JSON.parse(document.getElementById('report-data').textContent);
const map = L.map('map', {crs: L.CRS.Simple, minZoom: -4, zoomSnap: 0.25, attributionControl: false});
const bounds = [[-data.height, 0], [0, data.width]];
L.imageOverlay(data.image, bounds).addTo(map);
const seen = data.cameras.flatMap(c => [c.px, ...(c.truth_px ? [c.truth_px] : [])]).map(p => [-p[1], p[0]]);
map.fitBounds(seen.length ? L.latLngBounds(seen).pad(0.3) : bounds);
const tick = 8 * data.px_per_m;
const panel = document.getElementById('panel');
function fmt(v, d) { return v === undefined || v === null ? '-' : Number(v).toFixed(d); }
function show(c) {
  let rows = c.hypotheses.map((h, k) => `<tr><td>${k + 1}</td><td>${fmt(h.east_m, 1)}</td><td>${fmt(h.north_m, 1)}`
    + `</td><td>${fmt(h.heading_deg, 1)}</td><td>${fmt(h.score, 3)}</td><td>${fmt(h.error_m, 1)}</td></tr>`).join('');
  panel.innerHTML = `<h3 class="stem">${c.stem}</h3>`
    + (c.thumbnail ? `<img class="thumb" src="${c.thumbnail}" alt="${c.stem}">` : '')
    + `<p class="status">${c.status}</p><p>confidence ${fmt(c.confidence, 2)}, part ${c.part ?? '-'}, `
    + `heading ${fmt(c.heading_deg, 1)} deg, pitch ${fmt(c.pitch_deg, 1)} deg, error ${fmt(c.error_m, 2)} m</p>`
    + `<table><tr><th>#</th><th>east m</th><th>north m</th><th>heading</th><th>score</th><th>error m</th></tr>`
    + rows + '</table>';
  panel.dataset.stem = c.stem;
}
for (const c of data.cameras) {
  const at = [-c.px[1], c.px[0]];
  const h = c.heading_deg * Math.PI / 180;
  L.polyline([at, [at[0] + tick * Math.cos(h), at[1] + tick * Math.sin(h)]], {color: c.colour, weight: 2,
    interactive: false}).addTo(map);
  if (c.truth_px) {
    const t = [-c.truth_px[1], c.truth_px[0]];
    L.polyline([at, t], {color: '#000', weight: 0.6, opacity: 0.6, interactive: false}).addTo(map);
    L.circleMarker(t, {radius: 2, color: '#000', weight: 1, fill: false, interactive: false}).addTo(map);
  }
  const marker = L.circleMarker(at, {radius: 5, color: c.colour, fillColor: c.colour, fillOpacity: 0.9,
    weight: 1, className: 'camera'}).addTo(map);
  marker.getElement().setAttribute('data-stem', c.stem);
  marker.on('click', () => show(c));
}
const legend = document.getElementById('legend');
legend.innerHTML = data.legend.map(([name, colour]) =>
  `<span><i style="background:${colour}"></i>${name}</span>`).join(' ');
"""

_STYLE = """
body{font-family:sans-serif;max-width:1200px;margin:auto;padding:0 8px}
#view{display:flex;gap:12px;align-items:flex-start}#map{height:640px;flex:3;background:#222}
#panel{flex:1;min-width:260px;font-size:13px}#panel table{font-size:11px}.thumb{max-width:100%}
#legend span{margin-right:10px;font-size:12px}#legend i{display:inline-block;width:10px;height:10px;margin-right:4px}
img{max-width:100%}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}
pre{background:#f4f4f4;padding:6px;overflow-x:auto}
.simulation{background:#b00020;color:#fff;font-weight:bold;padding:8px}
"""


def write_report(out_dir: str | Path, site_dir: str | Path) -> Path:
    """Write ``OUT/report.html`` (module docstring) and return its path."""
    out_dir, site_dir = Path(out_dir), Path(site_dir)
    data = _map_data(out_dir, site_dir)
    sections = []
    alignment = out_dir / "aligned" / "alignment.json"
    if alignment.exists() and read_json_object(alignment).get("simulation"):
        sections.append('<p class="simulation">SIMULATION: the cross-view hypotheses of this run were drawn from '
                        "the truth (the simulated backend). Nothing here is a localization result.</p>")  # fmt: skip
    sections.append(f'<h2>Cameras on {html.escape(data["raster"])}</h2><div id="legend"></div><div id="view">'
                    '<div id="map"></div><div id="panel"><p>Click a camera.</p></div></div>')  # fmt: skip
    eval_dir = out_dir / "eval"
    if (eval_dir / "summaries.json").exists():
        sections.append(_tables(read_json_object(eval_dir / "summaries.json")))
        if (eval_dir / "cdf.png").exists():
            cdf = _data_uri((eval_dir / "cdf.png").read_bytes(), "image/png")
            sections.append(f'<h2>Error CDF</h2><img alt="error CDF" src="{cdf}">')
    consensus = _consensus_png(out_dir, data["cameras"])
    if consensus is not None:
        body = ("<p>Where each part put its images (dots, by part) and their top-1 hypotheses (grey crosses).</p>"
                f'<img alt="consensus per submodel" src="{_data_uri(consensus, "image/png")}">')  # fmt: skip
    elif pyplot() is None:
        body = "<p>Figures left out: matplotlib is not installed (pip install 'satsfm[report]').</p>"
    else:
        body = "<p>No SfM submodel: every image is placed by its own cross-view hypotheses.</p>"
    sections.append("<h2>Consensus per submodel</h2>" + body)
    if alignment.exists():
        sections.append(_parts_section(read_json_object(alignment)))
    sections.append(_images_section(data["cameras"]))
    if (out_dir / "summary.json").exists():
        text = json.dumps(read_json_object(out_dir / "summary.json"), indent=2)
        sections.append(f"<h2>summary.json</h2><pre>{html.escape(text)}</pre>")
    if (out_dir / "config.toml").exists():
        sections.append(f"<h2>config.toml</h2><pre>{html.escape((out_dir / 'config.toml').read_text())}</pre>")
    css = re.sub(r"url\([^)]*\)", "none", _asset("leaflet.css"))  # its icons are not used: nothing to fetch
    blob = json.dumps(data).replace("</", "<\\/")
    page = ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>satsfm report</title>"
            f"<style>{css}</style><style>{_STYLE}</style></head><body>"
            f"<h1>satsfm report: {html.escape(site_dir.name)}</h1>" + "\n".join(sections)
            + f'<script type="application/json" id="report-data">{blob}</script>'
            + f"<script>{_asset('leaflet.js')}</script><script>{_SCRIPT}</script></body></html>")  # fmt: skip
    path = out_dir / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
