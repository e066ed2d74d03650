"""``satsfm batch``: many sites through ``satsfm run``, and the challenge's leaderboard over them.

Each site runs into ``OUT/<site>/`` (resuming as ``satsfm run`` does); on the ``ray`` executor each site is
a task and, within it, so is each image of its cross-view passes (SfM of a site stays one task). Then
``OUT/leaderboard.json``: per site the WRIVA-CVGL score of its submission (``satsfm score``'s: P90 and
median horizontal error, fraction within 5 m), its images and time, or the one-line error it stopped with,
and ``mean_p90_error_m``, the challenge's leaderboard figure (the mean of the sites' P90s; a site without
``reference/`` has null scores and is left out of it, as is a failed one); ``OUT/leaderboard.md``, the same
and the paper's Table 3 with a row per site; ``OUT/index.html``, that page linking each site's report.
"""

from __future__ import annotations

import html
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from satsfm.config import BatchConfig, RunConfig
from satsfm.errors import SatsfmError
from satsfm.evaluation.cvgl import score_site_if_reference
from satsfm.evaluation.summaries import TABLE3_HEADER, fmt, table3_cells
from satsfm.executor import Executor, LocalExecutor
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.io.site import load_site
from satsfm.settings import to_toml

log = logging.getLogger(__name__)


def site_names(site_dirs: list[Path]) -> list[str]:
    """Each site's name (its folder's); a one-line error for a missing folder or two sites of one name."""
    names = []
    for site_dir in site_dirs:
        if not Path(site_dir).is_dir():
            raise SatsfmError(f"site folder not found: {site_dir}")
        names.append(Path(site_dir).resolve().name)
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise SatsfmError(f"two sites share the name {twice[0]!r}: each runs into OUT/<site name>/")
    return names


def run_site(shared: tuple[Path, RunConfig, Executor | None], site_dir: Path) -> dict[str, Any]:
    """One site through ``satsfm run`` into ``OUT/<site>/``: its images, time and the one-line error the
    input caused (not raised), the start of its leaderboard entry (``score_entry`` adds the scores)."""
    from satsfm.run import run

    out_root, conf, images_executor = shared
    entry: dict[str, Any] = {"images": None, "time_s": None, "error": None}
    started = time.perf_counter()
    try:
        site = load_site(site_dir, require_rasters=True)
        entry["images"] = len(site.image_paths)
        run(site.root, out_root / site.root.name, conf, executor=images_executor)
    except SatsfmError as exc:
        entry["error"] = str(exc)
    entry["time_s"] = round(time.perf_counter() - started, 1)
    return entry


def score_entry(site_dir: Path, out_root: Path, entry: dict[str, Any]) -> dict[str, Any]:
    """A finished site's entry with ``satsfm score``'s figures of its submission (the evaluation's part:
    null without ``reference/`` or after an error)."""
    submission = out_root / Path(site_dir).resolve().name / "submission"
    score = None if entry["error"] is not None else score_site_if_reference(site_dir, submission)
    figures = ("p90_error_m", "median_error_m", "fraction_within_5m")
    return {**{k: None if score is None else getattr(score, k) for k in figures}, **entry}


def _run_site_on_ray(shared: tuple[Path, RunConfig], site_dir: Path) -> dict[str, Any]:
    """``run_site`` as a Ray task: its images as tasks of their own on the same cluster."""
    from satsfm.scaleout import RayExecutor

    out_root, conf = shared
    with RayExecutor() as images:
        return run_site((out_root, conf, images), site_dir)


def batch(site_dirs: list[Path], out_dir: str | Path, conf: BatchConfig | None = None) -> dict[str, Any]:
    """Every site (module docstring); returns the leaderboard."""
    conf = (conf or BatchConfig()).validated()
    site_dirs = [Path(s) for s in site_dirs]
    names = site_names(site_dirs)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.toml").write_text(f"# satsfm batch {' '.join(map(str, site_dirs))}\n" + to_toml(conf))
    entries: dict[str, dict[str, Any]] = {}
    if conf.executor == "local":
        outcomes = LocalExecutor().map(run_site, (out_dir, conf.run, None), site_dirs)
        for index, entry in outcomes:
            entries[names[index]] = _logged(names[index], score_entry(site_dirs[index], out_dir, entry))
    else:
        from satsfm.scaleout import RayExecutor

        with RayExecutor(conf.workers, conf.ray_address) as executor:
            for index, entry in executor.map(_run_site_on_ray, (out_dir, conf.run), site_dirs):
                entries[names[index]] = _logged(names[index], score_entry(site_dirs[index], out_dir, entry))
    board = leaderboard({name: entries[name] for name in names})
    write_json(out_dir / "leaderboard.json", board)
    (out_dir / "leaderboard.md").write_text(leaderboard_markdown(board, out_dir))
    (out_dir / "index.html").write_text(index_html(board, out_dir))
    log.info("batch: %d site(s), %d failed; mean P90 %s m -> %s", len(names),
             sum(e["error"] is not None for e in entries.values()), fmt(board["mean_p90_error_m"]),
             out_dir / "leaderboard.json")  # fmt: skip
    return board


def _logged(name: str, entry: dict[str, Any]) -> dict[str, Any]:
    if entry["error"] is not None:
        log.warning("batch: site %s failed: %s", name, entry["error"])
    else:
        log.info("batch: site %s done in %.0f s, P90 %s m", name, entry["time_s"], fmt(entry["p90_error_m"]))
    return entry


def leaderboard(entries: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The sites' entries and their mean P90 (null when no site was scored)."""
    p90s = [e["p90_error_m"] for e in entries.values() if e["p90_error_m"] is not None]
    return {"sites": entries, "mean_p90_error_m": float(np.mean(p90s)) if p90s else None, "sites_scored": len(p90s)}


def _summaries(out_dir: Path, name: str) -> dict[str, Any] | None:
    path = out_dir / name / "eval" / "summaries.json"
    return read_json_object(path) if path.exists() else None


def leaderboard_markdown(board: dict[str, Any], out_dir: Path) -> str:
    lines = [f"# Leaderboard: mean P90 {fmt(board['mean_p90_error_m'])} m over {board['sites_scored']} "
             f"scored site(s) of {len(board['sites'])}", "",
             "| site | images | P90 (m) | median (m) | within 5 m | time (s) | error |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, e in board["sites"].items():
        within = "-" if e["fraction_within_5m"] is None else f"{100 * e['fraction_within_5m']:.0f}%"
        lines.append(f"| {name} | {e['images'] or '-'} | {fmt(e['p90_error_m'])} | {fmt(e['median_error_m'])} | "
                     f"{within} | {fmt(e['time_s'], 0)} | {e['error'] or ''} |")  # fmt: skip
    lines += [
        "",
        "Table 3: SfM and alignment per site (median errors)",
        "",
        f"| site | {TABLE3_HEADER} | baseline P90 m |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in board["sites"]:
        s = _summaries(out_dir, name)
        if s is not None:
            lines.append(f"| {name} | {table3_cells(s)} | {fmt(s['baseline']['p90_error_m'])} |")
    return "\n".join(lines) + "\n"


def index_html(board: dict[str, Any], out_dir: Path) -> str:
    """A page of the leaderboard, each site linked to its report (self-contained, nothing fetched)."""
    rows = []
    for name, e in board["sites"].items():
        link = html.escape(name)
        if (out_dir / name / "report.html").exists():
            link = f'<a href="{html.escape(name)}/report.html">{link}</a>'
        within = "" if e["fraction_within_5m"] is None else f"{100 * e['fraction_within_5m']:.0f}%"
        rows.append(f"<tr><td>{link}</td><td>{e['images'] or ''}</td><td>{fmt(e['p90_error_m'])}</td>"
                    f"<td>{fmt(e['median_error_m'])}</td><td>{within}</td><td>{fmt(e['time_s'], 0)}</td>"
                    f"<td>{html.escape(e['error'] or '')}</td></tr>")  # fmt: skip
    return ("<!doctype html><html><head><meta charset=\"utf-8\"><title>satsfm batch</title>"
            "<style>body{font-family:sans-serif;margin:2em}td,th{padding:.2em .8em;border-bottom:1px solid #ddd}"
            "</style></head><body>"
            f"<h1>Mean P90 {fmt(board['mean_p90_error_m'])} m over {board['sites_scored']} scored site(s)</h1>"
            "<table><tr><th>site</th><th>images</th><th>P90 (m)</th><th>median (m)</th><th>within 5 m</th>"
            f"<th>time (s)</th><th>error</th></tr>{''.join(rows)}</table></body></html>\n")  # fmt: skip
