"""``satsfm sfm``: a site's ground images -> M >= 1 COLMAP submodels under ``OUT/sfm/<id>/``.

Steps, each resumable (a rerun with the same settings skips finished steps; changed settings redo the
step and everything after it):

1. ``features``: SIFT per image through pycolmap, cameras from the user's calibration, else from EXIF
   (``satsfm.camera``), grouped as COLMAP groups them;
2. ``pairs``: VLAD retrieval top-N (exhaustive for small collections), plus spatial pairs from priors;
3. ``matches``: matching and strict geometric verification of the listed pairs;
4. ``prune``: doppelganger pruning of verified edges (priors-based when priors are given), listed;
5. ``mapping``: incremental mapping into every disjoint model, written with its ``submodel.json``, from a
   copy of the database without the pruned pairs (``database.db`` keeps every match), cameras
   self-calibrated (those without a focal length prior from two starts, ``_map_from_starts``); what still
   relates the models it left apart goes to ``submodel_links.json``. A run that started from another's
   matches (``matches_from``) and cut the same pairs as it copies its models instead of mapping again;
   one that cut other pairs maps once with the cameras as the other's models calibrated them.

Outputs in ``OUT/sfm/``: ``database.db``, ``pairs.txt``, ``pruned_pairs.json``, ``submodel_links.json``,
``logs/colmap.log.*``, ``<id>/{cameras,images,points3D}.bin`` + ``submodel.json`` (ids by decreasing
size), ``summary.json``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import shutil
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap
from tqdm import tqdm

from satsfm.camera.prior import ImageCamera, describe_sources, read_image_cameras
from satsfm.errors import SatsfmError
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.io.site import Site, load_site
from satsfm.sfm import colmap
from satsfm.sfm.config import SfmConfig
from satsfm.sfm.doppelganger import PrunedPair, prune_by_priors, vote_priors
from satsfm.sfm.pairs import (
    PosePrior,
    exhaustive_pairs,
    pairs_from_poses,
    pairs_from_retrieval,
    read_pairs,
    unique_pairs,
    write_pairs,
)
from satsfm.sfm.retrieval import Vlad, query_expansion, top_k_similar
from satsfm.sfm.submodel import Submodel, read_submodel, write_submodel
from satsfm.timing import timed

log = logging.getLogger(__name__)

STEPS = ("features", "pairs", "matches", "prune", "mapping")
STEP_SETTINGS = {
    "features": ("max_image_size", "max_num_features"),
    "pairs": ("num_neighbors", "vlad_clusters", "query_expansion", "prior_neighbors", "prior_max_distance_m",
              "prior_max_heading_diff_deg", "retrieval_with_priors", "seed"),
    "matches": ("min_num_inliers", "min_inlier_ratio", "ransac_max_trials"),
    "prune": ("doppelganger", "geo_prune_distance_m", "geo_prune_duplicate_distance_m", "geo_prune_max_yaw_diff_deg",
              "geo_vote_max_yaw_diff_deg", "geo_vote_radius_m"),
    "mapping": ("min_model_size", "init_min_num_inliers", "init_min_tri_angle_deg", "init_max_forward_motion",
                "abs_pose_min_num_inliers", "abs_pose_min_inlier_ratio", "self_calibrate", "self_calibrate_min_images",
                "self_calibrate_max_abs_k1", "unknown_focal_35mm", "mapping_num_threads"),
}  # fmt: skip


@dataclass(frozen=True)
class SfmResult:
    """The submodels (largest first) and the images no submodel registered."""

    out_dir: Path
    submodels: tuple[Submodel, ...]
    unregistered: tuple[str, ...]
    unreadable: tuple[str, ...]
    summary: dict


def camera_groups(cameras: Mapping[str, ImageCamera]) -> list[tuple[colmap.CameraSpec, list[str]]]:
    """Images sharing a COLMAP camera, as COLMAP's own reader groups them: a calibration is one camera
    (kept fixed); an EXIF prior one per image size, make, model and focal length; an image with neither
    one per size (focal 1.2 x the longest side, which COLMAP is told is a guess). SfM then self-calibrates
    every camera but the calibrated ones (``SfmConfig.self_calibrate``)."""
    groups: dict[tuple, list[str]] = {}
    specs: dict[tuple, colmap.CameraSpec] = {}
    for name, camera in cameras.items():
        width, height = camera.size
        if camera.calibrated and camera.intrinsics is not None:
            spec = colmap.CameraSpec.from_wriva(camera.intrinsics, fixed=True)
            key: tuple = ("calibration", spec)
        elif camera.intrinsics is not None:
            spec = colmap.CameraSpec.self_calibrating(camera.intrinsics.fx, width, height, prior_focal=True)
            key = ("exif", camera.size, camera.exif.device, round(camera.intrinsics.fx, 1))
        else:
            spec = colmap.CameraSpec.self_calibrating(1.2 * max(width, height), width, height, prior_focal=False)
            key = ("none", camera.size)
        groups.setdefault(key, []).append(name)
        specs[key] = spec
    return [(specs[key], group) for key, group in groups.items()]


def read_priors(path: str | Path) -> dict[str, PosePrior]:
    """Position priors ``{stem: {east_m, north_m, heading_deg}}`` (ENU about any origin; other keys are ignored)."""
    data = read_json_object(path)
    try:
        return {stem: PosePrior(float(p["east_m"]), float(p["north_m"]), float(p["heading_deg"]))
                for stem, p in data.items()}  # fmt: skip
    except (KeyError, TypeError, ValueError) as exc:
        raise SatsfmError(f"{path}: priors need east_m, north_m, heading_deg per image ({exc})") from None


def _digest(data: object) -> str:
    return hashlib.sha1(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


class _Steps:
    """Which steps are done, with the settings they ran with (``steps.json``)."""

    def __init__(self, out_dir: Path, conf: SfmConfig, input_keys: Mapping[str, str]):
        """``input_keys``: per step, a digest of what it reads besides the settings (cameras, priors)."""
        self.path = out_dir / "steps.json"
        self.done = _finished_steps(out_dir)
        self.keys = {}
        for step in STEPS:
            settings = {k: getattr(conf, k) for k in STEP_SETTINGS[step]}
            if step in input_keys:
                settings["inputs"] = input_keys[step]
            self.keys[step] = _digest(settings)
        stale = next((s for s in STEPS if self.done.get(s) != self.keys[s]), None)
        if stale is not None:  # a step that must rerun invalidates every later one
            for s in STEPS[STEPS.index(stale) :]:
                self.done.pop(s, None)

    def is_done(self, step: str) -> bool:
        return step in self.done

    def mark(self, step: str) -> None:
        self.done[step] = self.keys[step]
        write_json(self.path, self.done)


def run(
    site_dir: str | Path,
    out_dir: str | Path,
    conf: SfmConfig | None = None,
    priors: Mapping[str, PosePrior] | None = None,
    *,
    pairs_from_priors: bool = True,
    matches_from: str | Path | None = None,
    calibration: str | Path | None = None,
) -> SfmResult:
    """Run the SfM stage on a site into ``out_dir/sfm`` (resumable); see the module docstring.

    ``priors`` (keyed by image stem) add spatial pairs unless ``pairs_from_priors`` is False, and prune.
    ``matches_from``: another run folder of the site whose finished features, pairs and matches a new
    ``out_dir`` starts from (copied; they are redone where the settings differ), and whose models, mapped
    without pruning, are kept instead when the pruned ones register fewer images. ``calibration``: the
    user's calibration file (``satsfm.camera.calibration``); the other cameras come from EXIF
    (``satsfm.camera.prior``) and are self-calibrated."""
    conf = (conf or SfmConfig()).validated()
    site = load_site(site_dir)
    sfm_dir = Path(out_dir) / "sfm"
    sfm_dir.mkdir(parents=True, exist_ok=True)
    if matches_from is not None and not (sfm_dir / "steps.json").exists():
        _copy_matches(Path(matches_from) / "sfm", sfm_dir)
    cameras, unreadable = read_image_cameras(site, calibration)
    groups = camera_groups(cameras)
    priors = dict(priors or {})
    priors_key = _digest({k: vars(v) for k, v in priors.items()})
    steps = _Steps(
        sfm_dir,
        conf,
        {
            "features": _digest([[vars(spec), names] for spec, names in groups]),
            "pairs": priors_key if pairs_from_priors else _digest({}),
            "prune": priors_key,
        },
    )
    write_json(sfm_dir / "config.json", {"site": str(Path(site_dir).resolve()), "sfm": conf.to_dict(),
                                         "calibration": None if calibration is None else str(calibration),
                                         "num_priors": len(priors)})  # fmt: skip
    database = sfm_dir / "database.db"
    names = list(cameras)
    if not names:
        raise SatsfmError(f"site {site.root}: none of its {len(site.image_paths)} images can be read")
    for name in unreadable:
        log.warning("sfm: %s cannot be read; it is left out of SfM and listed as unreadable", name)
    timings: dict[str, float] = {}
    counts: dict[str, int] = {}
    progress = tqdm(total=len(STEPS), desc="sfm", unit="step", leave=False, disable=None)

    with colmap.colmap_log_to(sfm_dir / "logs"):
        with timed(timings, "features", progress.update):
            if not steps.is_done("features"):
                log.info("sfm: cameras of %d images: %s; %d COLMAP camera(s)", len(cameras), describe_sources(cameras),
                         len(groups))  # fmt: skip
                database.unlink(missing_ok=True)
                with tqdm(total=len(names), desc="sfm features", unit="img", leave=False, disable=None) as bar:
                    colmap.extract_features(database, site.image_dir, groups, conf, bar.update)
                steps.mark("features")

        pairs_path = sfm_dir / "pairs.txt"
        with timed(timings, "pairs", progress.update):
            if not steps.is_done("pairs"):
                write_pairs(pairs_path, select_pairs(database, names, conf, priors if pairs_from_priors else {}))
                steps.mark("pairs")
            counts["pairs"] = len(read_pairs(pairs_path))

        with timed(timings, "matches", progress.update):
            if not steps.is_done("matches"):
                colmap.match_pairs(database, pairs_path, conf)
                steps.mark("matches")

        pruned_path = sfm_dir / "pruned_pairs.json"
        with timed(timings, "prune", progress.update):
            if not steps.is_done("prune"):
                verified = colmap.read_verified_pairs(database, conf.min_num_inliers)
                voted, pruned = prune_pairs(verified, conf, priors)
                overruled = {stem: vars(p) for stem, p in sorted(voted.items()) if p != priors[stem]}
                write_json(pruned_path, {"verified": len(verified), "pruned": [p.to_dict() for p in pruned],
                                         "overruled_priors": overruled,
                                         "unjudged_priors": sorted(set(priors) - set(voted))})  # fmt: skip
                steps.mark("prune")
            pruned_record = read_json_object(pruned_path)
            counts["verified_pairs"] = pruned_record["verified"]
            counts["pruned_pairs"] = len(pruned_record["pruned"])
            counts["overruled_priors"] = len(pruned_record.get("overruled_priors", {}))

        links_path = sfm_dir / "submodel_links.json"
        with timed(timings, "mapping", progress.update):
            if not steps.is_done("mapping"):
                links_path.unlink(missing_ok=True)  # of the models about to be replaced: redone after mapping
                source = None if matches_from is None else Path(matches_from) / "sfm"
                if source is not None and _mapped_alike(source, steps, pruned_record):
                    _replace_models(source, sfm_dir)
                    pruned_record["models_from"] = str(source)
                    write_json(pruned_path, pruned_record)
                    log.info("sfm: the same %d pair(s) cut as in %s: its models kept, not mapped again",
                             counts["pruned_pairs"], source)  # fmt: skip
                else:
                    # on a copy without the pruned pairs (and with the self-calibrated cameras): the matches
                    # stay whole for another pruning, and for a second pass that starts from them
                    mapping_db = sfm_dir / "mapping.db"
                    shutil.copyfile(database, mapping_db)
                    colmap.remove_pairs(mapping_db, [tuple(p["names"]) for p in pruned_record["pruned"]])
                    fixed = {name for spec, group in groups if spec.fixed for name in group}
                    if source is not None and _same_cameras(source, steps):
                        fixed |= _adopt_calibration(mapping_db, source)
                    calibrate = conf.self_calibrate and any(n not in fixed for _, group in groups for n in group)
                    _map_from_starts(mapping_db, site, sfm_dir, conf, len(names), calibrate=calibrate,
                                     fixed_names=fixed)  # fmt: skip
                    mapping_db.unlink()
                    if source is not None and counts["pruned_pairs"]:
                        _keep_unpruned_if_they_register_more(source, sfm_dir)
                steps.mark("mapping")
    progress.close()

    submodels = tuple(read_submodel(d) for d in _submodel_dirs(sfm_dir))
    registered = {n for s in submodels for n in s.names}
    if not links_path.exists():  # mapping just ran, or ran in a version without the file
        _write_links(links_path, database, submodels, read_json_object(pruned_path), conf.min_num_inliers)
    links = read_json_object(links_path)["links"]
    unregistered = tuple(n for n in names if n not in registered)
    summary = {
        "num_images": len(site.image_paths),
        "num_registered": len(registered),
        "submodels": [{"id": s.id, "path": s.path.name, "num_images": len(s.images)} for s in submodels],
        "unregistered": list(unregistered),
        "unreadable": unreadable,
        "counts": counts,
        "submodel_links": links,
        "timings_s": {k: round(v, 2) for k, v in timings.items()},
    }
    write_json(sfm_dir / "summary.json", summary)
    log.info(
        "sfm: %d/%d images registered in %d submodel(s) %s with %d link(s) between them, %d pairs, %d verified, "
        "%d pruned, %.0f s -> %s",
        len(registered), len(site.image_paths), len(submodels), [len(s.images) for s in submodels], len(links),
        counts["pairs"], counts["verified_pairs"], counts["pruned_pairs"], sum(timings.values()), sfm_dir,
    )  # fmt: skip
    return SfmResult(sfm_dir, submodels, unregistered, tuple(unreadable), summary)


def submodel_links(
    verified: list[colmap.VerifiedPair], names_by_submodel: list[set[str]], cut: set[tuple[str, str]]
) -> list[dict]:
    """What relates each two submodels that the mapper left apart: the images both hold, and the verified
    pairs it mapped with (not ``cut``) from an image of one to an image of the other that the first does
    not hold. A weak link within one place (two-zones, 120 views: zone 1's three pieces are linked by 4 and 7
    pairs of up to 255 inliers through views of a far wall) or a stray pair between two places (its zones:
    1 pair, 36 inliers)."""
    links: dict[tuple[int, int], dict] = {}

    def link(i: int, j: int) -> dict:
        empty = {"submodels": [i, j], "shared_images": 0, "verified_pairs": 0, "max_inliers": 0}
        return links.setdefault((i, j), empty)

    models_of: dict[str, set[int]] = {}
    for k, names in enumerate(names_by_submodel):
        for name in names:
            models_of.setdefault(name, set()).add(k)
    for i, j in itertools.combinations(range(len(names_by_submodel)), 2):
        if shared := len(names_by_submodel[i] & names_by_submodel[j]):
            link(i, j)["shared_images"] = shared
    for pair in verified:
        if pair.names in cut:
            continue
        in_a, in_b = (models_of.get(name, set()) for name in pair.names)
        for i, j in {tuple(sorted(ij)) for ij in itertools.product(in_a - in_b, in_b - in_a)}:
            entry = link(i, j)
            entry["verified_pairs"] += 1
            entry["max_inliers"] = max(entry["max_inliers"], len(pair.inlier_matches))
    return [links[k] for k in sorted(links)]


def _write_links(path: Path, database: Path, submodels: Sequence[Submodel], pruned_record: dict,
                 min_num_inliers: int) -> None:  # fmt: skip
    """:func:`submodel_links` of ``submodels`` over the pairs they were mapped from: the verified ones less
    the pruned, or all of them when the unpruned models were kept."""
    cut = set() if "kept_unpruned_models" in pruned_record else {tuple(p["names"]) for p in pruned_record["pruned"]}
    verified = colmap.read_verified_pairs(database, min_num_inliers)
    write_json(path, {"links": submodel_links(verified, [set(s.names) for s in submodels], cut)})


def _finished_steps(sfm_dir: Path) -> dict:
    """The steps an SfM folder finished, with the keys they ran with (``steps.json``; none without it)."""
    return read_json_object(sfm_dir / "steps.json") if (sfm_dir / "steps.json").exists() else {}


def _copy_matches(source: Path, sfm_dir: Path) -> None:
    """The database, pair list and finished-step record of ``source`` up to the matches, into ``sfm_dir``
    (nothing when its matches are unfinished)."""
    done = _finished_steps(source)
    if "matches" not in done:
        return
    shutil.copyfile(source / "database.db", sfm_dir / "database.db")
    shutil.copyfile(source / "pairs.txt", sfm_dir / "pairs.txt")
    write_json(sfm_dir / "steps.json", {step: done[step] for step in STEPS[: STEPS.index("matches") + 1]})


def _mapped_alike(source: Path, steps: _Steps, pruned_record: dict) -> bool:
    """True when ``source`` (the SfM folder whose matches this run copied) mapped what this run is about to
    map: its steps ran with the same settings and inputs (the pruning's priors aside) and cut the same
    pairs, so its models are this run's (the mapper is deterministic up to the last bits of a pose)."""
    done = _finished_steps(source)
    if any(done.get(step) != steps.keys[step] for step in STEPS if step != "prune"):
        return False
    if not (source / "pruned_pairs.json").exists():
        return False
    theirs = read_json_object(source / "pruned_pairs.json")
    if "kept_unpruned_models" in theirs:  # its models were mapped without its cut
        return False

    def cut(record: dict) -> list:
        return sorted(tuple(p["names"]) for p in record["pruned"])

    return cut(theirs) == cut(pruned_record)


def _same_cameras(source: Path, steps: _Steps) -> bool:
    """True when ``source`` (an SfM folder) extracted its features and mapped with this run's settings and
    inputs, so its cameras are this run's, calibrated as this run would."""
    done = _finished_steps(source)
    return all(done.get(step) == steps.keys[step] for step in ("features", "mapping"))


def _adopt_calibration(database: Path, source: Path) -> set[str]:
    """The cameras ``source``'s models were mapped with (self-calibrated there) written into ``database``,
    to be kept as they are: a second pass maps once with them instead of calibrating again on a first
    mapping. The names of the images whose camera was adopted."""
    adopted, names = colmap.adopt_cameras(database, (pycolmap.Reconstruction(d) for d in _submodel_dirs(source)))
    log.info("sfm: %d camera(s) of %d images as %s's models calibrated them, kept as they are", adopted,
             len(names), source)  # fmt: skip
    return names


def _replace_models(source: Path, sfm_dir: Path) -> None:
    """``sfm_dir``'s submodel folders replaced by copies of ``source``'s."""
    for d in _submodel_dirs(sfm_dir):
        shutil.rmtree(d)
    for d in _submodel_dirs(source):
        shutil.copytree(d, sfm_dir / d.name)


def _keep_unpruned_if_they_register_more(source: Path, sfm_dir: Path) -> None:
    """Replace the pruned models in ``sfm_dir`` by ``source``'s when those register more images: cuts that
    cost registrations hit true pairs, where priors were wrong together over a stretch of a walk (the
    degraded step-3 campus, 40 views: 24 pairs cut, 39 registered in one model -> 37 in three, and the
    run's final P90 3.4 -> 70 m; sparse: 66 cut, 40 in one -> 39 in four). Noted in ``pruned_pairs.json``."""
    if not (source / "summary.json").exists():
        return
    before = read_json_object(source / "summary.json")["num_registered"]
    after = len({name for d in _submodel_dirs(sfm_dir) for name in read_submodel(d).names})  # models may share one
    if after >= before:
        return
    log.warning("sfm: the pruned models register %d images, the unpruned ones of %s %d: keeping those", after,
                source, before)  # fmt: skip
    _replace_models(source, sfm_dir)
    record = read_json_object(sfm_dir / "pruned_pairs.json")
    record["kept_unpruned_models"] = {"from": str(source), "registered_unpruned": before, "registered_pruned": after}
    write_json(sfm_dir / "pruned_pairs.json", record)


def select_pairs(database: Path, names: list[str], conf: SfmConfig, priors: Mapping[str, PosePrior]) -> list:
    """Retrieval top-N (all pairs when N covers the collection); with priors, spatial pairs plus a
    small retrieval top-k that catches images whose prior is wrong."""
    k = conf.retrieval_with_priors if priors else conf.num_neighbors
    if k >= len(names) - 1:
        retrieval = exhaustive_pairs(names)
    else:
        descriptors = colmap.read_descriptors(database)
        vlad = Vlad(conf.vlad_clusters)
        vlad.fit([descriptors[n] for n in names], np.random.default_rng([conf.seed, 1]))
        global_desc = query_expansion(np.stack([vlad.encode(descriptors[n]) for n in names]), conf.query_expansion)
        retrieval = pairs_from_retrieval(names, top_k_similar(global_desc, k))
    if not priors:
        return retrieval
    by_name = {n: priors[Path(n).stem] for n in names if Path(n).stem in priors}
    spatial = pairs_from_poses(by_name, conf.prior_neighbors, conf.prior_max_distance_m,
                               conf.prior_max_heading_diff_deg)  # fmt: skip
    return unique_pairs(retrieval + spatial)


def prune_pairs(
    verified: list[colmap.VerifiedPair], conf: SfmConfig, priors: Mapping[str, PosePrior]
) -> tuple[dict[str, PosePrior], list[PrunedPair]]:
    """The priors as the verified neighbours vote them, and the pairs they cut (``satsfm.sfm.doppelganger``)."""
    if conf.doppelganger == "none" or not priors:
        return dict(priors), []
    voted = vote_priors(verified, priors, radius_m=conf.geo_vote_radius_m,
                        max_yaw_diff_deg=conf.geo_vote_max_yaw_diff_deg)  # fmt: skip
    return voted, prune_by_priors(verified, voted, max_distance_m=conf.geo_prune_distance_m,
                                  max_yaw_diff_deg=conf.geo_prune_max_yaw_diff_deg,
                                  max_duplicate_distance_m=conf.geo_prune_duplicate_distance_m)  # fmt: skip


def _submodel_dirs(sfm_dir: Path) -> list[Path]:
    dirs = [d for d in sfm_dir.iterdir() if d.is_dir() and d.name.isdigit() and (d / "submodel.json").exists()]
    return sorted(dirs, key=lambda d: int(d.name))


def _registered_names(recs: Mapping[int, pycolmap.Reconstruction]) -> set[str]:
    """The images some model registers (an image two overlapping models hold counts once)."""
    return {rec.image(i).name for rec in recs.values() for i in rec.reg_image_ids()}


def _map_from_starts(database: Path, site: Site, sfm_dir: Path, conf: SfmConfig, num_images: int,
                     calibrate: bool, fixed_names: Collection[str] = ()) -> None:  # fmt: skip
    """``_map``, and where cameras with a guessed focal length are self-calibrated, ``_map`` again with those
    started at the collection's median 35 mm-equivalent focal length (of the cameras with a prior; with
    none, ``unknown_focal_35mm``): the refinement ends where its start leads it (docs/experiments.md). The
    mapping whose models register more images, then reproject them with the lower mean error, is kept."""
    priors_35mm, guessed = colmap.focal_priors_35mm(database) if calibrate else ([], 0)
    if not guessed:
        _map(database, site, sfm_dir, conf, num_images, calibrate=calibrate, fixed_names=fixed_names)
        return
    start_db, other = sfm_dir / "mapping-start.db", sfm_dir / "mapping-start"
    shutil.copyfile(database, start_db)  # before the first mapping's self-calibration writes to it
    shutil.rmtree(other, ignore_errors=True)
    other.mkdir()
    fits = {"guess": _mapping_fit(_map(database, site, sfm_dir, conf, num_images, calibrate=True,
                                       fixed_names=fixed_names))}  # fmt: skip
    start_35mm = float(np.median(priors_35mm)) if priors_35mm else conf.unknown_focal_35mm
    colmap.set_guessed_focals(start_db, start_35mm)
    fits["start"] = _mapping_fit(_map(start_db, site, other, conf, num_images, calibrate=True, fixed_names=fixed_names))
    kept = "start" if fits["start"] > fits["guess"] else "guess"
    log.info("sfm: cameras without a focal length prior started at COLMAP's guess map %d images at %.3f px, "
             "at %.1f mm (35 mm equivalent) %d at %.3f px: %s kept", fits["guess"][0], -fits["guess"][1],
             start_35mm, fits["start"][0], -fits["start"][1],
             "COLMAP's guess" if kept == "guess" else "the latter")  # fmt: skip
    if kept == "start":
        for d in _submodel_dirs(sfm_dir):
            shutil.rmtree(d)
        for d in _submodel_dirs(other):
            shutil.move(d, sfm_dir / d.name)
    shutil.rmtree(other)
    start_db.unlink()


def _mapping_fit(recs: Mapping[int, pycolmap.Reconstruction]) -> tuple[int, float]:
    """How well a mapping's models fit: the images they register, and minus the mean reprojection error
    (px) over all their observations (larger is better)."""
    observations = sum(r.compute_num_observations() for r in recs.values())
    error = sum(r.compute_mean_reprojection_error() * r.compute_num_observations() for r in recs.values())
    return len(_registered_names(recs)), -error / max(observations, 1)


def _map(database: Path, site: Site, sfm_dir: Path, conf: SfmConfig, num_images: int, calibrate: bool,
         fixed_names: Collection[str] = ()) -> dict[int, pycolmap.Reconstruction]:  # fmt: skip
    """Every model the mapper finds (self-calibrating first with ``calibrate``), written to
    ``sfm_dir/<id>/`` by decreasing size; the models by id."""
    for d in sfm_dir.iterdir():
        if d.is_dir() and (d.name.isdigit() or d.name == "mapper"):
            shutil.rmtree(d)
    passes = 2 if calibrate else 1
    kept: dict[int, pycolmap.Reconstruction] = {}
    for k in range(passes):
        shutil.rmtree(sfm_dir / "mapper", ignore_errors=True)
        desc = "sfm mapping" + (f" (pass {k + 1}/{passes})" if passes > 1 else "")
        with tqdm(total=num_images, desc=desc, unit="img", leave=False, disable=None) as bar:
            recs = colmap.incremental_mapping(database, site.image_dir, sfm_dir / "mapper", conf, lambda: bar.update())
        registered, before = _registered_names(recs), _registered_names(kept)
        if kept and len(registered) < len(before):
            log.info("sfm: the self-calibrated cameras register %d images against %d with their priors: priors kept",
                     len(registered), len(before))  # fmt: skip
            recs = kept
        largest = max(recs.values(), key=lambda r: r.num_reg_images(), default=None)
        if k + 1 < passes:
            if largest is None or largest.num_reg_images() < 5:
                break  # too little to calibrate on: keep the first pass
            kept = {i: pycolmap.Reconstruction(r) for i, r in recs.items()}
            fixed_ids = colmap.fixed_camera_ids(database, fixed_names)
            calibrated = colmap.self_calibrate(database, largest, conf.mapping_num_threads, fixed_ids,
                                               conf.self_calibrate_min_images,
                                               max_abs_k1=conf.self_calibrate_max_abs_k1)  # fmt: skip
            for camera_id, params in calibrated.items():
                if params is None:
                    log.info("sfm: camera %d's self-calibration diverged on %d images: it keeps its prior", camera_id,
                             largest.num_reg_images())  # fmt: skip
                else:
                    log.info("sfm: camera %d self-calibrated on %d images: %s", camera_id, largest.num_reg_images(),
                             ", ".join(f"{v:.4g}" for v in params))  # fmt: skip
    ordered = dict(enumerate(sorted(recs.values(), key=lambda r: -r.num_reg_images())))
    for k, rec in ordered.items():
        write_submodel(rec, k, sfm_dir / str(k))
    shutil.rmtree(sfm_dir / "mapper", ignore_errors=True)
    return ordered
