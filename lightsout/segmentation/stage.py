"""Pipeline glue for the segmentation stages (notebooks 03-05): train, score, record; align many flights.

- ``train_and_evaluate``: train the teacher (RGB) or the student (thermal), score it, write
  ``metrics.json`` and a recording (training curves and sample predictions).
  The teacher's ``metrics.json`` holds ``val`` (held-out tiles) and ``heldout`` (the pairs
  flights' RGB against true labels, never seen in training). The student's holds ``day`` (the
  aligned daytime set against the *true* thermal labels), ``night`` (night flights against true
  labels), ``pseudo`` (against the teacher's pseudo-labels), and writes the confusion file
  ``OUT/confusion/confusion.json`` computed, as in the paper, on the aligned daytime supervision set.
  Flights without true labels (a real site's) are not scored: ``heldout_skipped`` /
  ``night_skipped`` name them, and ``day_skipped`` says when no aligned frame has true labels.
- ``align_flights``: one aligned set per pairs flight, merged into one manifest; each flight's
  correspondences from ``correspondences_for`` (clicked pairs, or automatic from true depth).
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from .. import taxonomy as tx
from ..config import jsonable
from ..flight import has_truth_layer
from ..recording import record_training
from . import align, evaluate, train
from . import metrics as seg_metrics
from .recording import record_alignment

logger = logging.getLogger(__name__)


def _flight_label(flight_dir: Path) -> str:
    p = Path(flight_dir)
    return f"{p.parent.parent.name}_{p.name}" if p.parent.name == "flights" else p.name


def train_and_evaluate(
    conf: dict | None,
    data_dir: str | Path,
    out_dir: str | Path,
    preset: str,
    student: bool,
    eval_flights: list[str],
    eval_conf: dict | None = None,
    recording: str = "training.rrd",
) -> dict:
    """Train, evaluate and record; returns ``{"checkpoint", "metrics"}`` and writes ``OUT/metrics.json``."""
    out = Path(out_dir)
    conf = dict(conf or {})
    if student:
        conf.setdefault("model", {})
        conf["model"] = {**conf["model"], "in_channels": 1}
    best = train.main(conf, data_dir, out / "train", overwrite=True, preset=preset)
    metrics: dict = {}
    val = (
        json.loads((out / "train" / "val_metrics.json").read_text())
        if (out / "train" / "val_metrics.json").exists()
        else None
    )
    if val is not None:
        metrics["val"] = val
    key = "night" if student else "heldout"
    cam = (eval_conf or {}).get("camera") or ("thermal" if student else "rgb")
    scored = [f for f in eval_flights if has_truth_layer(f, "labels", cam)]
    unscored = [f for f in eval_flights if f not in scored]
    if unscored:
        # real flights: nothing to score them against (their recording still shows predictions)
        metrics[f"{key}_skipped"] = {
            _flight_label(Path(f)): f"no true {cam} labels (a real flight)" for f in unscored
        }
        logger.warning(
            "%s: %d flight(s) without true labels not scored: %s",
            key,
            len(unscored),
            ", ".join(map(str, unscored)),
        )
    flights_scores = []
    for f in scored:
        d = evaluate.main(eval_conf, best, f, out / "eval" / _flight_label(Path(f)), overwrite=True)
        flights_scores.append(json.loads((Path(d) / "metrics.json").read_text()))
    if flights_scores:
        metrics[key] = _pool(flights_scores)
        metrics[f"{key}_per_flight"] = {
            _flight_label(Path(f)): s["mean"] for f, s in zip(scored, flights_scores, strict=True)
        }
    if student:
        # the paper's C: on the aligned daytime supervision set, against the pseudo-labels
        d = evaluate.main({"split": "all"}, best, data_dir, out / "confusion", overwrite=True)
        metrics["pseudo"] = json.loads((Path(d) / "metrics.json").read_text())
        if _manifest_has(data_dir, "truth"):
            d = evaluate.main(
                {"split": "all", "reference": "truth"},
                best,
                data_dir,
                out / "eval" / "day_truth",
                overwrite=True,
            )
            metrics["day"] = json.loads((Path(d) / "metrics.json").read_text())
            # what the student learned from: the teacher's labels of the same frames vs truth
            pooled = _read_pseudo_label_scores(data_dir)
            if pooled is not None:
                metrics["pseudo_labels"] = pooled
        else:
            metrics["day_skipped"] = "no aligned frame has true thermal labels (real flights only)"
            logger.warning("day: %s", metrics["day_skipped"])
    history = (
        json.loads((out / "train" / "history.json").read_text())
        if (out / "train" / "history.json").exists()
        else []
    )
    samples = _samples(best, (scored + unscored)[:2], student, eval_conf)
    record_training(
        out / recording,
        "lightsout_student" if student else "lightsout_teacher",
        _flat_history(history),
        samples,
    )
    summary = {k: v for k, v in metrics.items()}
    (out / "metrics.json").write_text(json.dumps(jsonable(summary), indent=1) + "\n")
    logger.info(
        "%s: %s",
        "student" if student else "teacher",
        {
            k: (v.get("mean", {}).get("iou") if isinstance(v, dict) and "mean" in v else None)
            for k, v in metrics.items()
        },
    )
    return {
        "checkpoint": best,
        "metrics": {
            k: v["mean"] for k, v in metrics.items() if isinstance(v, dict) and "mean" in v
        },
    }


def _read_pseudo_label_scores(data_dir: str | Path) -> dict | None:
    """The merged aligned set's pooled pseudo-label scores against truth (``align_flights``)."""
    p = Path(data_dir) / "summary.json"
    return json.loads(p.read_text()).get("pseudo_label_vs_truth") if p.exists() else None


def _manifest_has(data_dir: str | Path, column: str) -> bool:
    """Whether any row of a data folder's ``manifest.csv`` has a non-empty ``column``."""
    man = pd.read_csv(Path(data_dir) / "manifest.csv", dtype=str, keep_default_na=False)
    return column in man and bool((man[column] != "").any())


def _pool(scores: list[dict]) -> dict:
    """Pool per-flight confusion counts into one score (a pixel-weighted mean over flights)."""
    from .metrics import scores as score_fn

    cm = sum(np.asarray(s["confusion"], np.float64) for s in scores)
    return {**score_fn(cm), "confusion": cm.astype(np.int64).tolist()}


def _flat_history(history) -> list[dict]:
    rows = history if isinstance(history, list) else history.get("epochs", [])
    out = []
    for h in rows:
        flat = {}
        for k, v in h.items():
            if isinstance(v, dict):
                flat.update(
                    {f"{k}_{kk}": vv for kk, vv in v.items() if isinstance(vv, int | float)}
                )
            elif isinstance(v, int | float):
                flat[k] = v
        out.append(flat)
    return out


def _samples(
    checkpoint: Path, flights: list[str], student: bool, eval_conf: dict | None
) -> list[dict]:
    """A few predictions on evaluation frames, for the recording."""
    from ..flight import read_flight
    from .align import predict, resolve_device
    from .models import load_checkpoint

    model, ck_conf = load_checkpoint(checkpoint)
    device = resolve_device("cpu")
    cam = (eval_conf or {}).get("camera") or ("thermal" if student else "rgb")
    out = []
    for f in flights:
        fl = read_flight(f)
        for fid in fl.frames.frame_id.iloc[:: max(1, len(fl.frames) // 2)][:2]:
            p = fl.image_path(cam, fid)
            if p is None:
                continue
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE if student else cv2.IMREAD_COLOR)
            if not student:
                img = img[..., ::-1].copy()
            cls, _ = predict(model, img, 1 if student else 3, device)
            tp = fl.truth_path("labels", cam, fid)
            truth = cv2.imread(str(tp), cv2.IMREAD_UNCHANGED) if tp.exists() else None
            out.append(
                {
                    "name": f"{_flight_label(Path(f))}_{fid}",
                    "image": img,
                    "prediction": cls,
                    "truth": truth,
                }
            )
    return out


def correspondences_for(
    flight: str | Path, correspondences: str | Path | dict | None
) -> str | None:
    """The correspondence CSV for one pairs flight (None: automatic from true depth).

    Raises:
        ValueError: the flight gets no CSV and has no true thermal depth (a real flight), or a
            CSV named for it does not exist.
    """
    f = Path(flight)
    site = f.parent.parent.name if f.parent.name == "flights" else f.name
    if isinstance(correspondences, dict):
        chosen = correspondences.get(site, correspondences.get(str(flight)))
    else:
        chosen = correspondences or None
    own = f.parent.parent / "correspondences.csv"  # a real site's clicked pairs (ingest)
    if not chosen and f.parent.name == "flights" and own.is_file():
        chosen = own
    if chosen:
        if not Path(chosen).is_file():
            raise ValueError(f"{f}: its correspondences file {chosen} does not exist")
        return str(chosen)
    if not has_truth_layer(f, "depth", "thermal"):
        raise ValueError(
            f"{f} has no true thermal depth for automatic RGB-thermal pairs (a real flight): "
            "click pairs on a few of its shots (lightsout align --record RGB THERMAL "
            "--correspondences pairs.csv; docs/real_flights.md) and name the file in "
            f"params.yaml, ingest.sites.{site}.correspondences"
        )
    return None


def align_flights(
    conf: dict | None,
    flights: list[str],
    teacher: str | Path,
    out_dir: str | Path,
    correspondences: str | Path | dict | None = None,
) -> dict:
    """Align every pairs flight (one homography per flight: each is one camera pair) and merge.

    ``correspondences``: one CSV of clicked pairs for every flight (one camera pair flew them
    all), or a mapping from site name (the folder above ``flights/``) or flight folder to its CSV.
    A flight given none takes its site's ``correspondences.csv`` (a real site has one, from
    ingest), or else automatic pairs from its true depth, which only the twin has.
    Every flight is checked before any is aligned. Writes ``OUT/<flight label>/`` per flight,
    ``OUT/manifest.csv`` over all of them and the recording ``OUT/align.rrd``
    (``lightsout.segmentation.recording.record_alignment``).
    """
    per_flight = {f: correspondences_for(f, correspondences) for f in flights}
    out = Path(out_dir)
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    parts, summaries, labels_by_flight = [], {}, {}
    cm_pseudo = np.zeros((tx.NUM_CLASSES, tx.NUM_CLASSES), np.int64)  # truth x pseudo, pooled
    for f in flights:
        label = _flight_label(Path(f))
        d = Path(
            align.main(conf, f, teacher, tmp / label, correspondences=per_flight[f], overwrite=True)
        )
        man = pd.read_csv(d / "manifest.csv", dtype={"tile_id": str, "sample_id": str})
        for col in ("image", "label", "truth", "rgb"):  # paths, relative to the merged folder
            if col in man:
                man[col] = [f"{label}/{p}" if isinstance(p, str) and p else "" for p in man[col]]
        man["tile_id"] = label + "_" + man["tile_id"].astype(str)
        parts.append(man)
        fit = json.loads((d / "homography.json").read_text())
        summaries[label] = {
            k: fit[k] for k in ("n_points", "n_inliers", "rmse_px", "median_px", "correspondences")
        }
        flight_summary = json.loads((d / "summary.json").read_text())
        pl = flight_summary["pseudo_label_vs_truth"]
        cm_pseudo += np.asarray(flight_summary["pseudo_label_confusion"], np.int64)
        labels_by_flight[label] = {
            "low_confidence_fraction": flight_summary["low_confidence_fraction"],
            "vs_truth_miou": None if pl is None else pl["mean"]["iou"],
            "vs_truth_pixel_accuracy": None if pl is None else pl["pixel_accuracy"],
        }
    pd.concat(parts).to_csv(tmp / "manifest.csv", index=False)
    labels = {_flight_label(Path(f)): Path(f) for f in flights}
    record_alignment(tmp / "align.rrd", {k: tmp / k for k in labels}, labels)
    (tmp / "summary.json").write_text(
        json.dumps(
            {
                "flights": flights,
                "homography_fit": summaries,
                "pseudo_labels": labels_by_flight,
                # pooled over the flights with true thermal labels (the twin's); null otherwise
                "pseudo_label_vs_truth": (
                    seg_metrics.scores(cm_pseudo) if cm_pseudo.sum() else None
                ),
            },
            indent=1,
        )
        + "\n"
    )
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return {
        "frames": int(sum(len(p) for p in parts)),
        "flights": len(parts),
        "homography_fit": summaries,
        "pseudo_labels": labels_by_flight,
    }
