"""Night adaptation of the student over several sites, held out by folds (beyond the paper).

Not a stage of the default pipeline (docs/segmentation.md, "Night adaptation", says why);
``tools/adapt_pass.py`` runs it, and a second localisation pass, on a finished run's outputs.

``adapt_students`` builds one night supervision set per site (``night_set.main``: the map
rendered at the first pass's confident track poses), then, per fold of sites, fine-tunes the day
student on the night sets of the *other* folds' sites and scores it on this fold's night flights.
So no site's adapted student has seen that site's night frames, its labels or its map: the
figures are held out, site by site. Each site gets the student of its own fold::

    OUT/night_sets/<site>/            the site's night supervision set (night_set.py)
    OUT/folds/<k>/data/manifest.csv   the merged training set of fold k's student
    OUT/folds/<k>/train/              best.pt, history.json, ... (lightsout.segmentation.train)
    OUT/folds/<k>/confusion/          C[y, k] on the student's own supervision set (the paper's
                                      recipe, with the map's labels in the teacher's place)
    OUT/students/<site>/best.pt       the student for <site> (a copy of its fold's), and its
    OUT/students/<site>/confusion.json  confusion file, for a second localisation pass
    OUT/eval/<site>/{day,adapted}/    both students scored on the site's night flight vs truth
    OUT/metrics.json                  per site: frames used, label quality, night mIoU before/after
    OUT/adapt.rrd                     training curves and, per site, a night frame with its map
                                      labels, both students' predictions and the truth

Configuration (``default_conf``): ``night_set`` (``night_set.default_conf``), ``preset`` and
``train`` (overrides of ``lightsout.segmentation.train``; the model is always the day student's
architecture, started from its weights), ``eval`` (``lightsout.segmentation.evaluate`` conf).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

import cv2
import pandas as pd
import torch

from ..config import ConfigError, jsonable, merge_conf
from ..flight import read_flight
from ..recording import record_training
from ..segmentation import evaluate, train
from ..segmentation.align import predict, resolve_device
from ..segmentation.models import load_checkpoint
from . import night_set

logger = logging.getLogger(__name__)

default_conf: dict = {
    "night_set": dict(night_set.default_conf),
    "preset": "cpu",
    "train": {"epochs": 6, "samples_per_epoch": 400, "lr": 1e-3},
    "eval": {"camera": "thermal"},
}


def check_folds(folds: list[list[str]], sites: list[str]) -> list[list[str]]:
    """Folds must partition ``sites`` into at least two non-empty groups.

    Raises:
        ConfigError: fewer than two folds, an empty fold, a site in none or in two folds, or a
            fold naming a site that is not in ``sites``.
    """
    folds = [list(f) for f in folds]
    if len(folds) < 2 or any(not f for f in folds):
        raise ConfigError(
            f"adapt.folds must split the sites into at least two non-empty folds, got {folds}: "
            "a site's student is trained on the other folds' night flights"
        )
    seen = [s for f in folds for s in f]
    unknown = sorted(set(seen) - set(sites))
    twice = sorted({s for s in seen if seen.count(s) > 1})
    missing = sorted(set(sites) - set(seen))
    if unknown or twice or missing:
        raise ConfigError(
            f"adapt.folds {folds} must hold every site of {sites} once "
            f"(unknown {unknown}, in two folds {twice}, in none {missing})"
        )
    return folds


def merge_sets(set_dirs: dict[str, Path], out_dir: Path) -> Path:
    """One manifest over several night sets (paths relative to ``out_dir``, ids prefixed by site)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = []
    for site, d in set_dirs.items():
        man = pd.read_csv(d / "manifest.csv", dtype={"tile_id": str, "sample_id": str})
        rel = Path(os.path.relpath(d, out_dir))
        for col in ("image", "label", "truth"):
            man[col] = [str(rel / p) if isinstance(p, str) and p else "" for p in man[col]]
        man["tile_id"] = site + "_" + man["tile_id"].astype(str)
        parts.append(man)
    pd.concat(parts).to_csv(out_dir / "manifest.csv", index=False)
    return out_dir


def adapt_students(
    conf: dict | None,
    sites: dict[str, dict],
    folds: list[list[str]],
    student: str | Path,
    out_dir: str | Path,
) -> dict:
    """Night sets, one fine-tuned student per fold, scores and recording (module docstring).

    Args:
        conf: overrides of ``default_conf``.
        sites: site -> {"flight": night flight dir, "labelled_map": fuse's ``labelled/``,
            "track": the first pass's ``closed_loop.csv``}.
        folds: a partition of the sites (``check_folds``).
        student: the day student checkpoint.
        out_dir: output folder (written through ``OUT.partial``, renamed at the end).

    Returns:
        The ``metrics.json`` content.
    """
    user = dict(conf or {})
    train_over = user.pop("train", None) or {}  # checked against the trainer's keys below
    c = merge_conf(default_conf, user, "adapt")
    c["train"] = {**default_conf["train"], **train_over}
    train.resolve_conf(c["preset"], c["train"])  # an unknown training key fails before any work
    folds = check_folds(folds, list(sites))
    out = Path(out_dir)
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    sets, summaries = {}, {}
    for site, inp in sites.items():
        d = tmp / "night_sets" / site
        try:
            summaries[site] = night_set.main(
                c["night_set"], inp["flight"], inp["labelled_map"], d, track_csv=inp.get("track")
            )
            sets[site] = d
        except night_set.NoUsableFrames as e:  # reported in metrics.json, not dropped silently
            logger.warning("adapt %s: %s", site, e)
            summaries[site] = {
                "frames_used": 0,
                "frames_in_flight": len(read_flight(inp["flight"]).frames),
                "why_none": str(e),
                "labels_vs_truth": None,
            }
    _, student_conf = load_checkpoint(student)
    model_conf = dict(student_conf["model"], encoder_weights_path=None)
    metrics: dict = {"conf": c, "folds": folds, "sites": {}}
    history_all: list[dict] = []
    for k, fold in enumerate(folds):
        train_sites = [s for f in folds if f is not fold for s in f]
        fd = tmp / "folds" / str(k)
        with_frames = {s: sets[s] for s in train_sites if s in sets}
        if not with_frames:
            raise RuntimeError(
                f"adapt: fold {fold} has no training frames: no night frame of {train_sites} "
                f"qualified ({ {s: summaries[s].get('why_none') for s in train_sites} })"
            )
        data = merge_sets(with_frames, fd / "data")
        tconf = merge_conf(
            train.resolve_conf(c["preset"], c["train"]),
            {"model": model_conf, "init_checkpoint": str(student)},
            "adapt.train",
        )
        best = train.main(tconf, data, fd / "train", overwrite=True)
        evaluate.main({"split": "all"}, best, data, fd / "confusion", overwrite=True)
        hist = json.loads((fd / "train" / "history.json").read_text())
        history_all += [
            {f"fold{k}_{kk}": vv for kk, vv in h.items() if isinstance(vv, int | float)}
            for h in (hist if isinstance(hist, list) else hist.get("epochs", []))
        ]
        for site in fold:
            sd = tmp / "students" / site
            sd.mkdir(parents=True)
            shutil.copyfile(best, sd / "best.pt")
            shutil.copyfile(fd / "confusion" / "confusion.json", sd / "confusion.json")
            scores = {}
            for name, ck in (("day", Path(student)), ("adapted", best)):
                e = evaluate.main(
                    c["eval"], ck, sites[site]["flight"], tmp / "eval" / site / name, overwrite=True
                )
                scores[name] = json.loads((Path(e) / "metrics.json").read_text())["mean"]
            q = summaries[site]["labels_vs_truth"]
            metrics["sites"][site] = {
                "fold": k,
                "trained_on": train_sites,
                "trained_on_frames": {s: summaries[s]["frames_used"] for s in train_sites},
                "frames_used": summaries[site]["frames_used"],
                "frames_in_flight": summaries[site]["frames_in_flight"],
                "map_labels_miou": None if q is None else q["mean"]["iou"],
                "map_labels_pixel_accuracy": None if q is None else q.get("pixel_accuracy"),
                "night_miou_day_student": scores["day"]["iou"],
                "night_miou_adapted": scores["adapted"]["iou"],
            }
    samples = _samples(sites, sets, student, tmp / "students")
    record_training(tmp / "adapt.rrd", "lightsout_adapt", history_all, samples)
    (tmp / "metrics.json").write_text(json.dumps(jsonable(metrics), indent=1) + "\n")
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    for site, m in metrics["sites"].items():
        logger.info(
            "adapt %s: %d/%d frames, map labels %.3f; night mIoU %.3f -> %.3f (trained on %s)",
            site,
            m["frames_used"],
            m["frames_in_flight"],
            m["map_labels_miou"] or float("nan"),
            m["night_miou_day_student"],
            m["night_miou_adapted"],
            m["trained_on"],
        )
    return metrics


def _samples(sites: dict, sets: dict, student: Path, students_dir: Path) -> list[dict]:
    """Per site one night frame: its map labels, both students' predictions and the truth."""
    device = resolve_device("cpu")
    day, _ = load_checkpoint(student, device)
    out = []
    with torch.inference_mode():
        for site in sets:
            man = pd.read_csv(sets[site] / "manifest.csv", dtype={"tile_id": str})
            row = man.iloc[len(man) // 2]
            img = cv2.imread(str(sets[site] / row.image), cv2.IMREAD_GRAYSCALE)
            lab = cv2.imread(str(sets[site] / row.label), cv2.IMREAD_UNCHANGED)
            truth = (
                cv2.imread(str(sets[site] / row.truth), cv2.IMREAD_UNCHANGED)
                if isinstance(row.truth, str) and row.truth
                else None
            )
            adapted, _ = load_checkpoint(students_dir / site / "best.pt", device)
            name = f"{site}_{row.tile_id}"
            out.append({"name": f"{name}/map_labels", "image": img, "prediction": lab})
            out.append(
                {
                    "name": f"{name}/day_student",
                    "image": img,
                    "prediction": predict(day, img, 1, device)[0],
                    "truth": truth,
                }
            )
            out.append(
                {
                    "name": f"{name}/adapted_student",
                    "image": img,
                    "prediction": predict(adapted, img, 1, device)[0],
                    "truth": truth,
                }
            )
    return out
