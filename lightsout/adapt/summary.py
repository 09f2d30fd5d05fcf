"""The night adaptation table: per site, the first pass against the second (``tools/adapt_pass.py``).

Not part of the pipeline's report: the default pipeline runs no second pass (docs/segmentation.md,
section 5).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import pandas as pd

from ..evaluation.report import cell, finite_or_nan


@dataclass
class AdaptationResult:
    """One site's night adaptation (``lightsout.adapt``) and both passes' tracks."""

    segmentation: dict  # data/seg/night/metrics.json "sites"[site]
    first: pd.DataFrame  # the first pass's track comparison (comparison.csv rows)
    adapted: pd.DataFrame  # the same with the adapted student


def adaptation_section(adaptation: Mapping[str, AdaptationResult]) -> tuple[list[str], dict]:
    """The night adaptation section (beyond the paper): per site, first pass against second.

    Returns:
        (markdown lines, ``adaptation`` metrics {site: {metric: value}}).
    """
    rows, metrics = [], {}
    for site, a in adaptation.items():
        sg = a.segmentation
        first, second = a.first.set_index("track"), a.adapted.set_index("track")
        m = {
            "frames_used": sg.get("frames_used"),
            "map_labels_miou": finite_or_nan(sg.get("map_labels_miou")),
            "night_miou_day_student": finite_or_nan(sg.get("night_miou_day_student")),
            "night_miou_adapted": finite_or_nan(sg.get("night_miou_adapted")),
        }
        cells = {}
        for track, name in (("fixes_only", "fixes"), ("closed_loop", "closed_loop")):
            for key in ("rmse_2d_m", "median_2d_m", "pct_gt_5m"):
                for tag, comp in (("first", first), ("adapted", second)):
                    v = comp[key][track] if track in comp.index else float("nan")
                    m[f"{name}_{key}_{tag}"] = finite_or_nan(v)
            cells[name] = (
                f"{cell(m[f'{name}_rmse_2d_m_first'])} / {cell(m[f'{name}_median_2d_m_first'])} -> "
                f"{cell(m[f'{name}_rmse_2d_m_adapted'])} / {cell(m[f'{name}_median_2d_m_adapted'])}"
            )
        metrics[site] = m
        trained = sg.get("trained_on_frames") or {}
        rows.append({
            "site": site,
            "student trained on (frames)": ", ".join(f"{k} ({v})" for k, v in trained.items()),
            "own frames labelled by the map": f"{sg.get('frames_used')} / {sg.get('frames_in_flight')}",
            "map labels mIoU %": cell(100 * m["map_labels_miou"], 1),
            "night mIoU %: day -> adapted": f"{cell(100 * m['night_miou_day_student'], 1)} -> "
            f"{cell(100 * m['night_miou_adapted'], 1)}",
            "fixes RMSE / median (m)": cells["fixes"],
            "closed loop RMSE / median (m)": cells["closed_loop"],
            "closed loop % > 5 m": f"{cell(m['closed_loop_pct_gt_5m_first'], 1)} -> "
            f"{cell(m['closed_loop_pct_gt_5m_adapted'], 1)}",
        })  # fmt: skip
    lines = [
        "## Night adaptation: the student fine-tuned on map-labelled night frames (beyond the paper)",
        "",
        "The semantic map, rendered at the first pass's confident closed-loop poses, labels night "
        "frames; the day student is fine-tuned on them (`lightsout.adapt`, docs/segmentation.md). "
        "A site's student learned only from the *other* folds' night flights, so its night mIoU "
        "(against the true labels) and the second pass (the same localiser and filter with that "
        "student and its confusion matrix) are held out. *Map labels mIoU*: the site's own map "
        "labels at its tracked poses against the truth (what the other fold's student learns "
        "from this site). The first pass is the pipeline's `track` stage.",
        "",
        pd.DataFrame(rows).to_markdown(index=False, disable_numparse=True),
        "",
    ]
    return lines, metrics
