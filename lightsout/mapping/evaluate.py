"""Map quality against ground truth: cloud accuracy/completeness, heights and label agreement.

Used on the digital twin, whose ``lightsout.twin.sample_surface_points`` gives true labelled
surface points and ``lightsout.twin.surface_height_at`` the true surface's height anywhere.
``cloud_accuracy`` and ``label_agreement`` use nearest-neighbour distances to the samples
(scipy's cKDTree); ``height_accuracy`` compares each point's height with the surface under it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def cloud_accuracy(
    xyz: np.ndarray, true_xyz: np.ndarray, completeness_tol_m: float = 0.5
) -> dict[str, float]:
    """Accuracy (cloud -> truth distances) and completeness (truth points near the cloud).

    Args:
        xyz: (N, 3) reconstructed points.
        true_xyz: (M, 3) true surface samples.
        completeness_tol_m: a true point is covered if a cloud point lies within this distance.

    Returns:
        ``median_m``, ``p90_m``, ``mean_m`` of the cloud-to-truth distances and ``completeness``
        (fraction of true points covered), plus the counts.
    """
    from scipy.spatial import cKDTree

    d, _ = cKDTree(true_xyz).query(xyz, k=1)
    back, _ = cKDTree(xyz).query(true_xyz, k=1, distance_upper_bound=completeness_tol_m)
    return {
        "num_points": int(len(xyz)),
        "num_true_points": int(len(true_xyz)),
        "median_m": float(np.median(d)),
        "p90_m": float(np.percentile(d, 90)),
        "mean_m": float(d.mean()),
        "completeness": float(np.isfinite(back).mean()),
        "completeness_tol_m": float(completeness_tol_m),
    }


def height_accuracy(xyz: np.ndarray, true_z: np.ndarray) -> dict[str, float]:
    """Height errors of a cloud against the true surface height under each of its points.

    The distance to the nearest *sample* of the true surface (``cloud_accuracy``) has a floor
    set by the samples' spacing, and where the cloud lies on a regular grid its median follows
    the grid's phase against the samples' (on a 0.25 m sampling, 0.07 or 0.13 m for clouds
    with the same heights, docs/mapping.md "The dense cloud's error"). This one does not:
    ``true_z`` is the surface's own height at each point's x, y (the twin's
    ``surface_height_at``), as a DSM comparison measures it.

    Args:
        xyz: (N, 3) reconstructed points.
        true_z: (N,) true surface height at each point's x, y (NaN off the surface).

    Returns:
        ``median_m``, ``p90_m``, ``mean_m`` of ``|z - true_z|``, ``bias_m`` (the median of
        ``z - true_z``), ``share_within_20cm`` (the share within 0.2 m), and the points compared.
    """
    true_z = np.asarray(true_z, dtype=float).reshape(-1)
    if len(true_z) != len(xyz):
        raise ValueError(f"height_accuracy: {len(xyz)} points but {len(true_z)} true heights")
    ok = np.isfinite(true_z)
    if not ok.any():
        raise ValueError("height_accuracy: no point lies over the true surface")
    dz = xyz[ok, 2] - true_z[ok]
    a = np.abs(dz)
    return {
        "num_points": int(ok.sum()),
        "median_m": float(np.median(a)),
        "p90_m": float(np.percentile(a, 90)),
        "mean_m": float(a.mean()),
        "bias_m": float(np.median(dz)),
        "share_within_20cm": float(np.mean(a <= 0.2)),
    }


def label_agreement(
    xyz: np.ndarray,
    cls: np.ndarray,
    true_xyz: np.ndarray,
    true_cls: np.ndarray,
    max_dist_m: float = 1.0,
) -> dict[str, float]:
    """Fraction of labelled points whose class equals that of the nearest true surface point.

    Points farther than ``max_dist_m`` from the truth (reconstruction outliers) are excluded and
    counted; unlabelled points (255) are excluded and counted.
    """
    from scipy.spatial import cKDTree

    d, j = cKDTree(true_xyz).query(xyz, k=1)
    near = d <= max_dist_m
    lab = cls != 255
    use = near & lab
    agree = cls[use] == true_cls[j[use]]
    return {
        "agreement": float(agree.mean()) if use.any() else float("nan"),
        "num_compared": int(use.sum()),
        "num_unlabelled": int((~lab).sum()),
        "num_far_from_truth": int((~near).sum()),
        "max_dist_m": float(max_dist_m),
    }


def camera_accuracy(
    R_est: np.ndarray, C_est: np.ndarray, R_true: np.ndarray, C_true: np.ndarray
) -> dict[str, float]:
    """Registered cameras against their true poses: centre offsets and rotation angles.

    Args:
        R_est, C_est: (N, 3, 3) world-from-camera rotations and (N, 3) centres of the model.
        R_true, C_true: the same cameras' true poses, in the same frame.

    Returns:
        horizontal RMSE, median and max and vertical RMSE of the centre offsets (m), and the
        median and max angle of ``R_true^T R_est`` (degrees).
    """
    d = np.asarray(C_est, float) - np.asarray(C_true, float)
    h = np.hypot(d[:, 0], d[:, 1])
    cos = (np.einsum("nji,nji->n", np.asarray(R_true, float), np.asarray(R_est, float)) - 1) / 2
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return {
        "num_cameras": int(len(d)),
        "horizontal_rmse_m": float(np.sqrt(np.mean(h**2))),
        "horizontal_median_m": float(np.median(h)),
        "horizontal_max_m": float(h.max()),
        "vertical_rmse_m": float(np.sqrt(np.mean(d[:, 2] ** 2))),
        "rotation_median_deg": float(np.median(ang)),
        "rotation_max_deg": float(ang.max()),
    }


def cameras_vs_truth(flight_dir: str | Path, reconstruction_dir: str | Path) -> dict[str, float]:
    """``camera_accuracy`` of the registered cameras of ``reconstruction_dir/sparse`` against the
    true poses of the flight they came from (``truth/poses.csv``: a twin flight)."""
    from ..flight import read_flight
    from .colmap_io import read_views

    fl = read_flight(flight_dir)
    views = {v.name: v for v in read_views(Path(reconstruction_dir) / "sparse")}
    rows = fl.frames[fl.frames["image_rgb"].isin(list(views))]
    truth = fl.truth.set_index("frame_id").loc[rows.frame_id].reset_index()
    R_true, C_true = fl.camera_pose("rgb", truth)
    names = rows["image_rgb"].tolist()
    R_est = np.array([views[n].R_world_from_cam for n in names])
    C_est = np.array([views[n].centre for n in names])
    return camera_accuracy(R_est, C_est, R_true, C_true)


def evaluate_twin(
    site_dir: str | Path, reconstruction_dir: str | Path, map_dir: str | Path | None = None
) -> dict:
    """Accuracy of a twin site's dense (and sparse) cloud and, if given, a fused map's labels.

    Args:
        site_dir: a ``lightsout twin`` site.
        reconstruction_dir: ``lightsout reconstruct`` output (``dense.ply`` optional).
        map_dir: ``lightsout fuse`` output, optional.

    Returns:
        ``{"sparse": ..., "dense": ..., "dense_height": ..., "labelled": ..., "edges": ...}``
        (the parts that exist).
    """
    import yaml

    from ..geometry.geodesy import LocalFrame
    from ..semantic_map import read_map
    from ..twin import sample_surface_points, surface_height_at
    from .colmap_io import model_points
    from .import_cloud import read_cloud

    rec = Path(reconstruction_dir)
    txyz, tcls = sample_surface_points(site_dir, spacing_m=0.25)
    out: dict = {"sparse": cloud_accuracy(model_points(rec / "sparse")[0], txyz)}
    if (rec / "dense.ply").exists():
        o = yaml.safe_load((rec / "report.yaml").read_text())["origin"]
        frame = LocalFrame(o["lat0"], o["lon0"], o["h0"])
        xyz = read_cloud(rec / "dense.ply", frame, "local_enu")[0]
        out["dense"] = cloud_accuracy(xyz, txyz)
        out["dense_height"] = height_accuracy(xyz, surface_height_at(site_dir, xyz[:, :2]))
    if map_dir is not None:
        for name in ("labelled", "map"):
            m = read_map(Path(map_dir) / name)
            out["edges" if name == "map" else name] = label_agreement(m.xyz, m.cls, txyz, tcls, 0.5)
        out["prune"] = yaml.safe_load((Path(map_dir) / "fusion.yaml").read_text())["prune"]
    return out


if __name__ == "__main__":
    import argparse
    import json

    p = argparse.ArgumentParser(description="evaluate a twin site's reconstruction / map")
    p.add_argument("site")
    p.add_argument("reconstruction")
    p.add_argument("map", nargs="?")
    a = p.parse_args()
    print(json.dumps(evaluate_twin(a.site, a.reconstruction, a.map), indent=1))
