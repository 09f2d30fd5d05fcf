"""Train the RGB teacher or the thermal student (stage A and B of the paper).

``main(conf, data_dir, out_dir)`` trains DeepLabV3+ on an aggregated (``aggregate``) or aligned
(``align``) folder with Adam and class-weighted cross-entropy (ignore pixels excluded), keeps the
best-validation checkpoint, and resumes after an interruption (refusing a changed config). It
writes::

    OUT/last.pt        # model + optimiser + scaler + epoch + history (for resuming)
    OUT/best.pt        # the best-validation model (by mean IoU) and its config
    OUT/history.json   # per-epoch loss, val scores, throughput (images/s), wall time of the
                       # epoch's training and of its validation (train_seconds, val_seconds)
    OUT/val_metrics.json  # Table-III scores of best.pt on the val split

Checkpoints hold only tensors and plain data, and are read with ``torch.load(weights_only=True)``.

Precision (``models.autocast``): ``precision: auto`` uses fp16 autocast + GradScaler on CUDA, bf16
autocast on a CPU that runs bf16 natively (AVX-512 or AMX: ``models.cpu_has_fast_bf16``) and fp32
on any other CPU, where bf16 is emulated and about 10x slower (session 29); ``bf16`` forces bf16
autocast, ``fp32`` disables it. Each epoch of ``history.json`` records what ran (``precision``).
Multi-GPU: launch with ``torchrun --nproc_per_node N -m lightsout train
...``; each rank takes a shard of the same seeded weighted sample, gradients are averaged by DDP,
validation confusion matrices are summed over ranks, and rank 0 writes the files.

Config keys (``default_conf``): ``model`` (see ``models``), ``epochs``, ``batch_size``, ``lr``,
``weight_decay``, ``bn_momentum`` (BatchNorm running-stat momentum; null = cumulative average,
which suits very short runs), ``class_weighting`` (``inverse_sqrt`` of the train pixel frequency, or ``none``),
``max_class_weight``, ``lr_schedule`` (``constant``, or ``cosine``: linear warm-up over
``warmup_fraction`` of all steps, then cosine decay to zero at the last step of ``epochs``; growing
``epochs`` on resume stretches the remaining schedule), ``augment`` (random flips/rot90 and gain/offset jitter),
``invert_prob`` and ``gamma_max`` (intensity augmentation for the thermal student, applied with
``augment``: each crop is inverted, ``255 - x``, with probability ``invert_prob`` and remapped by
a gamma drawn log-uniformly in ``[1/gamma_max, gamma_max]``; 0 and 1 = off. Day and night thermal
share the class boundaries but not their polarity: by day roofs and roads are the warm surfaces,
by night water and trees, so a student that learned the day's polarity reads the night wrongly),
``zoom_range`` (``[lo, hi]``, with ``augment``: each training crop is ``input_size / z`` pixels
of the tile resampled to ``input_size``, ``z`` log-uniform in the range, as if the flight were
flown ``z`` times lower; ``[1, 1]`` = off. The twin's teacher trains on mapping frames from one
height, 120 m above ground, and labels RGB-thermal pairs taken from 30 to 175 m),
``weighted_sampling``
(use the manifest's inverse-size weights), ``samples_per_epoch`` (0 = sum of weights),
``max_val_tiles`` (0 = all), ``label_column`` (the manifest column trained and validated on:
``label``, or ``truth`` in an aligned folder to train the student on true labels, an upper bound
for what its pseudo-labels allow), ``init_checkpoint`` (a lightsout checkpoint of the same
architecture to start from, e.g. the student from the teacher; null = from scratch or
``model.encoder_weights_path``), ``precision``, ``device`` (``auto``/``cpu``/``cuda``), ``num_workers``, ``num_threads`` (torch CPU threads; 0 =
torch's default),
``seed``, ``distill`` (beyond the paper, off by default: ``teacher``, a 3-channel lightsout
checkpoint, e.g. the RGB teacher; with it, every training tile of an aligned folder (its
manifest's ``rgb`` column: the warped RGB crop) is labelled once by the teacher's whole softmax,
and the loss adds ``weight * T^2`` times the class-weighted mean over labelled pixels of
KL(teacher || student) at temperature ``T`` = ``temperature`` (Hinton et al.'s soft targets, see
``distillation_loss``). The hard-label cross-entropy stays. The soft labels are kept in memory as
uint8 probabilities, ``K`` bytes per tile pixel (2 MB per 512 px tile); ``zoom_range`` is refused
with it).
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from .. import taxonomy as tx
from ..config import ConfigError, conf_digest, merge_conf
from ..threads import torch_threads
from . import metrics, models
from .aggregate import read_manifest
from .align import predict_probs
from .nets import check_input_scale

logger = logging.getLogger(__name__)

default_conf = {
    "model": dict(models.default_conf),
    "epochs": 10,
    "batch_size": 8,
    "lr": 5e-4,
    "weight_decay": 0.0,
    "lr_schedule": "constant",
    "warmup_fraction": 0.05,
    "bn_momentum": 0.1,
    "class_weighting": "inverse_sqrt",
    "max_class_weight": 10.0,
    "augment": True,
    "invert_prob": 0.0,
    "gamma_max": 1.0,
    "zoom_range": [1.0, 1.0],
    "weighted_sampling": True,
    "samples_per_epoch": 0,
    "max_val_tiles": 0,
    "label_column": "label",
    "init_checkpoint": None,
    "distill": {"teacher": None, "weight": 1.0, "temperature": 2.0},
    "precision": "auto",
    "device": "auto",
    "num_workers": 0,
    "num_threads": 0,
    "seed": 0,
}

#: presets: model preset + training defaults
confs = {
    "paper": {"model": models.confs["mit_b5"], "batch_size": 8, "lr": 1e-4, "epochs": 50},
    # from scratch on a CPU budget of minutes: a cosine schedule from a high peak (measured runs in
    # docs/segmentation.md, "Training budget on the CPU")
    "cpu": {
        "model": models.confs["mobilenet_v2"],
        "batch_size": 8,
        "lr": 3e-3,
        "lr_schedule": "cosine",
        "epochs": 10,
    },
    "cpu_mit": {
        "model": models.confs["mit_b0"],
        "batch_size": 8,
        "lr": 3e-3,
        "lr_schedule": "cosine",
        "epochs": 10,
    },
}


def resolve_conf(preset: str | None, overrides: dict | None = None) -> dict:
    """Defaults, then preset ``preset`` (a key of ``confs``), then ``overrides``."""
    conf = default_conf
    if preset is not None:
        if preset not in confs:
            raise KeyError(f"unknown training preset {preset!r}; known: {sorted(confs)}")
        conf = merge_conf(conf, confs[preset], "train")
    return merge_conf(conf, overrides, "train")


def crop_side(model_conf: dict) -> int:
    """A training crop's side in tile pixels: ``input_size / input_scale`` (the network resamples
    it to ``input_size``). Raises ValueError for a scale outside (0, 1]."""
    return round(model_conf["input_size"] / check_input_scale(model_conf.get("input_scale", 1.0)))


class TileDataset(torch.utils.data.Dataset):
    """Tiles of one split of an aggregated/aligned folder.

    Items: ``(image (C, S, S) uint8, labels (S, S) int64)``; training items are random crops of
    side ``input_size`` (the caller passes ``crop_side`` of the model config) with flips/rot90
    (seeded by ``(seed, epoch, draw)``), val items the whole tile, padded (ignore) to a multiple
    of 16.
    """

    def __init__(
        self,
        data_dir: Path,
        split: str,
        in_channels: int,
        input_size: int,
        augment: bool,
        seed: int = 0,
        max_tiles: int = 0,
        label_column: str = "label",
        invert_prob: float = 0.0,
        gamma_max: float = 1.0,
        zoom_range: tuple[float, float] | list[float] = (1.0, 1.0),
    ):
        if not 0.0 <= invert_prob <= 1.0 or gamma_max < 1.0:
            raise ConfigError(
                f"train.invert_prob must be in [0, 1] and train.gamma_max >= 1, "
                f"got {invert_prob} and {gamma_max}"
            )
        zoom = tuple(float(z) for z in zoom_range)
        if len(zoom) != 2 or not (0 < zoom[0] <= zoom[1] < math.inf):
            raise ConfigError(
                f"train.zoom_range must be [lo, hi] with 0 < lo <= hi, got {zoom_range}"
            )
        self.invert_prob, self.gamma_max, self.zoom = float(invert_prob), float(gamma_max), zoom
        self.root = Path(data_dir)
        man = read_manifest(self.root)
        if label_column not in man.columns:
            raise ConfigError(
                f"{self.root / 'manifest.csv'}: no column {label_column!r} for train.label_column "
                f"(columns: {list(man.columns)})"
            )
        self.label_column = label_column
        self.table = man[man.split == split].reset_index(drop=True)
        if max_tiles:
            self.table = self.table.iloc[:max_tiles]
        self.split, self.in_channels, self.size = split, in_channels, input_size
        self.augment, self.seed, self.epoch = augment, seed, 0
        #: per tile, the teacher's softmax as (H, W, K) uint8 (``set_soft_labels``); None = off
        self.soft: list[np.ndarray] | None = None

    def set_soft_labels(self, soft: list[np.ndarray]) -> None:
        """Give every tile its soft labels, (H, W, K) uint8 probabilities (x 255) on the tile's
        pixel grid; training items then carry the matching crop as a third element (K, S, S)."""
        if len(soft) != len(self):
            raise ValueError(f"{len(soft)} soft-label maps for {len(self)} tiles")
        if self.zoom != (1.0, 1.0):
            raise ConfigError("train.distill cannot be combined with train.zoom_range")
        self.soft = soft

    def __len__(self) -> int:
        return len(self.table)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Tile ``i``'s image (RGB order when it has colour) and its labels."""
        row = self.table.iloc[i]
        img = cv2.imread(str(self.root / row.image), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise OSError(
                f"{self.root / 'manifest.csv'}: cannot read tile {row.tile_id} ({row.image})"
            )
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return img, self.read_label(i)

    def read_label(self, i: int) -> np.ndarray:
        """Tile ``i``'s labels (the ``label_column`` file)."""
        row = self.table.iloc[i]
        label = row[self.label_column]
        lab = cv2.imread(str(self.root / label), cv2.IMREAD_UNCHANGED)
        if lab is None:
            raise OSError(f"{self.root / 'manifest.csv'}: cannot read tile {row.tile_id} ({label})")
        return lab

    def __getitem__(self, key: int | tuple[int, int]) -> tuple[torch.Tensor, ...]:
        """``key``: a tile index, or ``(draw, tile)`` from ``ShardedWeightedSampler`` (the crop and
        augmentation of a training item are seeded by ``(seed, epoch, draw)``). Training items
        with soft labels (``set_soft_labels``) carry their crop of them, (K, S, S) uint8."""
        draw, i = key if isinstance(key, tuple) else (key, key)
        img, lab = self.read(i)
        soft = None
        if self.split == "train":
            rng = np.random.default_rng((self.seed, self.epoch, draw))
            if self.soft is not None:
                soft = self.soft[i]
                if soft.shape[:2] != lab.shape:
                    raise ValueError(
                        f"tile {self.table.tile_id[i]}: soft labels {soft.shape[:2]} "
                        f"!= labels {lab.shape}"
                    )
                # the soft labels ride along as extra channels: the same crop, rotation and flip
                two_d = img.ndim == 2
                stacked, lab = _random_crop(np.dstack([img, soft]), lab, self.size, rng)
                img, soft = stacked[..., : -soft.shape[2]], stacked[..., -soft.shape[2] :]
                img = img[..., 0] if two_d else img
            elif self.zoom == (1.0, 1.0) or not self.augment:  # no draw: crops as before zoom_range
                img, lab = _random_crop(img, lab, self.size, rng)
            else:
                img, lab = _random_zoom_crop(img, lab, self.size, rng, self.zoom)
            if self.augment:
                img, lab, soft = _augment(img, lab, rng, soft)
                img = _remap_intensity(img, rng, self.invert_prob, self.gamma_max)
        else:
            img, lab = _pad16(img, lab)
        x = models.to_tensor_image(img, self.in_channels)
        y = torch.from_numpy(lab.astype(np.int64))
        if soft is None:
            return x, y
        return x, y, torch.from_numpy(np.ascontiguousarray(soft.transpose(2, 0, 1)))


def _random_crop(img: np.ndarray, lab: np.ndarray, size: int, rng: np.random.Generator):
    h, w = lab.shape
    if h < size or w < size:
        img, lab = _pad_to(img, lab, max(h, size), max(w, size))
        h, w = lab.shape
    y0, x0 = int(rng.integers(0, h - size + 1)), int(rng.integers(0, w - size + 1))
    return img[y0 : y0 + size, x0 : x0 + size], lab[y0 : y0 + size, x0 : x0 + size]


def _random_zoom_crop(
    img: np.ndarray, lab: np.ndarray, size: int, rng: np.random.Generator, zoom: tuple
):
    """A crop seen at a zoom drawn log-uniformly in ``zoom``: ``size / z`` pixels resampled to
    ``size`` (z > 1: as if flown lower, objects larger; z < 1: higher), labels by nearest pixel."""
    z = math.exp(rng.uniform(math.log(zoom[0]), math.log(zoom[1])))
    side = max(8, int(round(size / z)))
    img, lab = _random_crop(img, lab, side, rng)
    if side != size:
        interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
        img = cv2.resize(img, (size, size), interpolation=interp)
        lab = cv2.resize(lab, (size, size), interpolation=cv2.INTER_NEAREST)
    return img, lab


def _augment(
    img: np.ndarray, lab: np.ndarray, rng: np.random.Generator, soft: np.ndarray | None = None
):
    """Rotate by k x 90 deg, flip, and jitter the gain and offset of ``img``; ``soft`` (H, W, K),
    if given, takes the same rotation and flip. Returns ``(img, lab, soft)``."""
    k = int(rng.integers(0, 4))
    img, lab = np.rot90(img, k, (0, 1)), np.rot90(lab, k, (0, 1))
    flip = rng.random() < 0.5
    if flip:
        img, lab = img[:, ::-1], lab[:, ::-1]
    if soft is not None:
        soft = np.rot90(soft, k, (0, 1))
        soft = np.ascontiguousarray(soft[:, ::-1] if flip else soft)
    gain, offset = rng.uniform(0.8, 1.2), rng.uniform(-20, 20)
    img = (img.astype(np.float32) * gain + offset).clip(0, 255).astype(np.uint8)
    return np.ascontiguousarray(img), np.ascontiguousarray(lab), soft


def _remap_intensity(
    img: np.ndarray, rng: np.random.Generator, invert_prob: float, gamma_max: float
) -> np.ndarray:
    """Invert (probability ``invert_prob``) and gamma-remap (log-uniform in [1/g, g]) a uint8 crop.

    The random numbers are drawn only for the augmentations switched on, so a config with both
    off gives the same crops as before these keys existed.
    """
    if invert_prob > 0 and rng.random() < invert_prob:
        img = 255 - img
    if gamma_max > 1:
        gamma = math.exp(rng.uniform(-math.log(gamma_max), math.log(gamma_max)))
        lut = np.round(255.0 * (np.arange(256) / 255.0) ** gamma).astype(np.uint8)
        img = lut[img]
    return np.ascontiguousarray(img)


def _pad_to(img: np.ndarray, lab: np.ndarray, h: int, w: int):
    pi = np.zeros((h, w, *img.shape[2:]), img.dtype)
    pl = np.full((h, w), tx.IGNORE, lab.dtype)
    pi[: img.shape[0], : img.shape[1]] = img
    pl[: lab.shape[0], : lab.shape[1]] = lab
    return pi, pl


def _pad16(img: np.ndarray, lab: np.ndarray):
    h, w = lab.shape
    H, W = -(-h // 16) * 16, -(-w // 16) * 16
    return (img, lab) if (H, W) == (h, w) else _pad_to(img, lab, H, W)


def distillation_loss(
    logits: torch.Tensor,
    soft: torch.Tensor,
    labels: torch.Tensor,
    weight: torch.Tensor,
    temperature: float,
) -> torch.Tensor:
    """The soft-target term: class-weighted mean over labelled pixels of KL(teacher || student).

    Args:
        logits: (B, K, S, S) student logits.
        soft: (B, K, S, S) the teacher's probabilities, uint8 (x 255) or float in [0, 1].
        labels: (B, S, S) hard labels; ``IGNORE`` pixels (outside the RGB overlap) do not count.
        weight: (K,) class weights, taken at each pixel's hard label (as the cross-entropy's).
        temperature: T; both distributions are softened to ``softmax(z / T)``. The teacher's
            softened distribution is ``p^(1/T)`` renormalised, exactly ``softmax(log p / T)``;
            its probabilities are floored at half a quantisation step (0.5 / 255).

    Returns:
        The scalar ``sum_i w_i KL_i / sum_i w_i`` (not yet multiplied by ``T^2``); NaN where no
        pixel is labelled, as ``F.cross_entropy`` gives.
    """
    if temperature <= 0:
        raise ConfigError(f"train.distill.temperature must be > 0, got {temperature}")
    q = soft.float() / 255.0 if soft.dtype == torch.uint8 else soft.float()
    log_t = torch.log_softmax(torch.log(q.clamp_min(0.5 / 255.0)) / temperature, 1)
    log_s = torch.log_softmax(logits.float() / temperature, 1)
    kl = (log_t.exp() * (log_t - log_s)).sum(1)  # (B, S, S)
    valid = labels != tx.IGNORE
    w = weight.to(kl.device)[labels.clamp(0, weight.numel() - 1)] * valid
    return (kl * w).sum() / w.sum()


@torch.no_grad()
def teacher_soft_labels(ds: TileDataset, teacher: str | Path, device: torch.device) -> list:
    """The teacher's softmax on each tile's RGB crop (the manifest's ``rgb`` column), as (H, W, K)
    uint8 probabilities (x 255, rounded) on the tile's pixel grid.

    Raises:
        ConfigError: the folder has no ``rgb`` column (an aligned folder from before it, or an
            aggregated one: re-run ``lightsout align``), or ``teacher`` is not a 3-channel model.
        OSError: an RGB crop cannot be read or its size differs from its label's.
    """
    if "rgb" not in ds.table.columns:
        raise ConfigError(
            f"{ds.root / 'manifest.csv'}: no 'rgb' column for train.distill (the warped RGB crops "
            "of an aligned folder); rebuild the folder with `lightsout align`"
        )
    model, tconf = models.load_checkpoint(teacher, device)
    if tconf["model"]["in_channels"] != 3:
        raise ConfigError(f"train.distill.teacher {teacher}: not an RGB (3-channel) model")
    out = []
    for i in range(len(ds)):
        row = ds.table.iloc[i]
        path = ds.root / str(row.rgb)
        rgb = cv2.imread(str(path), cv2.IMREAD_COLOR)
        lab = ds.read_label(i)
        if rgb is None or rgb.shape[:2] != lab.shape:
            raise OSError(
                f"{ds.root / 'manifest.csv'}: tile {row.tile_id}: RGB crop {path} unreadable or "
                f"not the size of its labels {lab.shape}"
            )
        prob = predict_probs(model, cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB), 3, device)
        out.append((prob.permute(1, 2, 0).cpu().numpy() * 255 + 0.5).astype(np.uint8))
    return out


def class_weights(ds: TileDataset, how: str, max_weight: float) -> torch.Tensor:
    """(K,) cross-entropy weights from the train split's pixel frequencies.

    ``inverse_sqrt``: w_k = 1/sqrt(f_k), scaled to pixel-weighted mean 1 and clipped to
    ``max_weight``; classes absent from the split get weight 1 (they have no pixels anyway).
    """
    K = tx.NUM_CLASSES
    if how == "none":
        return torch.ones(K)
    if how != "inverse_sqrt":
        raise ConfigError(f"train.class_weighting must be 'inverse_sqrt' or 'none', got {how!r}")
    counts = np.zeros(K, np.float64)
    for i in range(len(ds)):
        lab = ds.read_label(i)
        counts += np.bincount(lab[lab != tx.IGNORE].ravel(), minlength=K)[:K]
    freq = counts / max(1.0, counts.sum())
    w = np.ones(K)
    present = freq > 0
    w[present] = 1.0 / np.sqrt(freq[present])
    w[present] /= (w[present] * freq[present]).sum()
    return torch.tensor(np.minimum(w, max_weight), dtype=torch.float32)


class ShardedWeightedSampler(torch.utils.data.Sampler):
    """A seeded weighted sample with replacement, sharded over DDP ranks (rank::world).

    Yields ``(draw, tile)`` pairs: ``draw`` is the position in the epoch's whole sample, so that a
    tile drawn twice gets two different random crops and augmentations (``TileDataset`` seeds them
    by draw), the same on any number of ranks.
    """

    def __init__(
        self, weights: np.ndarray, num_samples: int, seed: int, rank: int = 0, world: int = 1
    ):
        self.w = torch.tensor(np.array(weights, dtype=np.float64))
        self.n, self.seed, self.rank, self.world, self.epoch = num_samples, seed, rank, world, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 1000003 + self.epoch)
        if self.w.numel() == 0:
            return iter([])
        idx = torch.multinomial(self.w, self.n, replacement=True, generator=g).tolist()
        return iter(list(enumerate(idx))[self.rank :: self.world])

    def __len__(self) -> int:
        return len(range(self.rank, self.n, self.world))


def lr_factor(schedule: str, step: int, total: int, warmup_fraction: float) -> float:
    """Multiplier of the base learning rate at optimiser step ``step`` (0-based) of ``total``.

    ``constant``: 1. ``cosine``: ``(step + 1) / warmup`` during the first ``warmup`` =
    ``ceil(warmup_fraction * total)`` steps, then ``0.5 (1 + cos(pi p))`` with ``p`` going from 0 at
    the end of the warm-up to 1 at the last step.
    """
    if schedule == "constant":
        return 1.0
    if schedule != "cosine":
        raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {schedule!r}")
    warmup = max(1, math.ceil(warmup_fraction * total))
    if step < warmup:
        return (step + 1) / warmup
    p = min(1.0, (step - warmup) / max(1, total - 1 - warmup))
    return 0.5 * (1.0 + math.cos(math.pi * p))


def _dist_info() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def _device(conf: dict, local_rank: int) -> torch.device:
    want = conf["device"]
    if want == "auto":
        want = "cuda" if torch.cuda.is_available() else "cpu"
    if want == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError("train.device is 'cuda' but no CUDA device is available")
        return torch.device("cuda", local_rank)
    return torch.device(want)


def _precision(conf: dict, device: torch.device) -> str:
    """What ``conf["precision"]`` runs as on ``device`` (``models.precision_name``)."""
    if conf["precision"] not in models.PRECISIONS:
        raise ConfigError(
            f"train.precision must be one of {', '.join(models.PRECISIONS)}, "
            f"got {conf['precision']!r}"
        )
    return models.precision_name(device, conf["precision"])


def _autocast(conf: dict, device: torch.device):
    _precision(conf, device)  # refuses an unknown value by its config name
    return models.autocast(device, conf["precision"])


def _save(obj: dict, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def _write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2))
    tmp.replace(path)


@torch.no_grad()
def evaluate_loader(model, loader, device, conf, world: int = 1) -> np.ndarray:
    """Sum the (K, K) confusion matrix of ``model`` over ``loader`` (and over DDP ranks)."""
    model.eval()
    K = tx.NUM_CLASSES
    cm = torch.zeros(K, K, dtype=torch.int64)
    for x, y in loader:
        with _autocast(conf, device):
            logits = model(models.normalize(x.to(device)))
        pred = logits.argmax(1).cpu()
        cm += torch.as_tensor(metrics.confusion_matrix(y, pred, K))
    if world > 1:
        cm_d = cm.to(device)
        torch.distributed.all_reduce(cm_d)
        cm = cm_d.cpu()
    return cm.numpy()


def main(
    conf: dict | None,
    data_dir: str | Path,
    out_dir: str | Path,
    overwrite: bool = False,
    preset: str | None = None,
) -> Path:
    """Train on ``data_dir`` and return the path of the best checkpoint.

    Args:
        conf: overrides (over ``preset`` over ``default_conf``).
        data_dir: an aggregated or aligned folder with ``manifest.csv``.
        out_dir: checkpoint folder; an unfinished run there is resumed.
        overwrite: discard a previous run in ``out_dir`` instead of resuming.
        preset: a key of ``confs``.

    Returns:
        ``out_dir/best.pt``.

    Raises:
        ConfigError: ``out_dir`` holds a run with a different config (and not ``overwrite``).
        ValueError: the train or val split is empty.
    """
    conf = resolve_conf(preset, conf)
    # for this run, not for the caller; on a shared CPU, fewer threads than cores avoids OpenMP
    # oversubscription (3x here)
    with torch_threads(conf["num_threads"]):
        return _main(conf, data_dir, out_dir, overwrite)


def _main(
    conf: dict,
    data_dir: str | Path,
    out_dir: str | Path,
    overwrite: bool,
) -> Path:
    data_dir, out_dir = Path(data_dir), Path(out_dir)
    rank, world, local_rank = _dist_info()
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    device = _device(conf, local_rank)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    # epochs may grow on resume (train longer); num_workers/device do not change the numbers
    frozen = {
        k: v for k, v in conf.items() if k not in ("epochs", "num_workers", "num_threads", "device")
    }
    digest = conf_digest({"conf": frozen, "data": str(data_dir.resolve())})
    if rank == 0:
        logger.info("train conf (%s): %s", digest, json.dumps(conf))
    out_dir.mkdir(parents=True, exist_ok=True)
    last, best = out_dir / "last.pt", out_dir / "best.pt"
    state = None
    if last.exists() and not overwrite:
        state = torch.load(last, map_location="cpu", weights_only=True)
        if state.get("digest") != digest:
            raise ConfigError(
                f"{last}: a run with a different config (digest {state.get('digest')} != {digest}) is "
                "here; refusing to resume. Use another out_dir or overwrite=True (--overwrite)."
            )
        if state["epoch"] >= conf["epochs"] and best.exists():
            logger.info(
                "train: %s already finished (%d epochs); nothing to do", out_dir, state["epoch"]
            )
            return best

    torch.manual_seed(conf["seed"])
    mc = conf["model"]
    train_ds = TileDataset(
        data_dir,
        "train",
        mc["in_channels"],
        crop_side(mc),
        conf["augment"],
        conf["seed"],
        label_column=conf["label_column"],
        invert_prob=conf["invert_prob"],
        gamma_max=conf["gamma_max"],
        zoom_range=conf["zoom_range"],
    )
    val_ds = TileDataset(
        data_dir,
        "val",
        mc["in_channels"],
        crop_side(mc),
        False,
        conf["seed"],
        conf["max_val_tiles"],
        conf["label_column"],
    )
    if len(train_ds) == 0 or len(val_ds) == 0:
        raise ValueError(
            f"{data_dir}: train ({len(train_ds)}) and val ({len(val_ds)}) tiles must both be non-empty"
        )
    kd = conf["distill"]
    if kd["teacher"]:
        t_kd = time.perf_counter()
        train_ds.set_soft_labels(teacher_soft_labels(train_ds, kd["teacher"], device))
        if rank == 0:
            logger.info(
                "train: soft labels of %d tiles from %s in %.1f s (weight %g, T %g)",
                len(train_ds),
                kd["teacher"],
                time.perf_counter() - t_kd,
                kd["weight"],
                kd["temperature"],
            )
    weights = (
        train_ds.table["weight"].to_numpy(float)
        if conf["weighted_sampling"]
        else np.ones(len(train_ds))
    )
    n_samples = int(conf["samples_per_epoch"]) or int(round(weights.sum()))
    sampler = ShardedWeightedSampler(weights, n_samples, conf["seed"], rank, world)
    train_loader = torch.utils.data.DataLoader(
        train_ds,
        conf["batch_size"],
        sampler=sampler,
        num_workers=conf["num_workers"],
        drop_last=False,
    )
    val_idx = list(range(rank, len(val_ds), world))
    val_loader = torch.utils.data.DataLoader(
        torch.utils.data.Subset(val_ds, val_idx), 1, num_workers=conf["num_workers"]
    )

    model = models.build_model(mc, quiet=bool(conf["init_checkpoint"]))
    if conf["init_checkpoint"] and state is None:
        models.init_from_checkpoint(model, conf["init_checkpoint"], mc["in_channels"])
    model = model.to(device)
    for mod in model.modules():
        if isinstance(mod, torch.nn.modules.batchnorm._BatchNorm):
            mod.momentum = conf["bn_momentum"]  # null = cumulative average (short runs, tests)
    cw = (
        state["class_weights"]
        if state is not None
        else class_weights(train_ds, conf["class_weighting"], conf["max_class_weight"])
    )
    if rank == 0:
        logger.info(
            "train: %d train tiles (%d samples/epoch), %d val tiles, class weights %s",
            len(train_ds),
            n_samples,
            len(val_ds),
            np.round(cw.numpy(), 3).tolist(),
        )
    opt = torch.optim.Adam(model.parameters(), lr=conf["lr"], weight_decay=conf["weight_decay"])
    precision = _precision(conf, device)
    scaler = torch.amp.GradScaler("cuda", enabled=precision == "fp16-amp")
    if rank == 0:
        logger.info(
            "train: precision %s on %s (conf %r%s)", precision, device.type, conf["precision"],
            "; this CPU has no fast bf16, so auto trains in fp32"
            if device.type == "cpu" and conf["precision"] == "auto" and precision == "fp32"
            else "",
        )  # fmt: skip
    start, history, best_miou = 0, [], -1.0
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        if state.get("scaler"):
            scaler.load_state_dict(state["scaler"])
        start, history, best_miou = state["epoch"], json.loads(state["history"]), state["best_miou"]
        logger.info(
            "train: resuming %s at epoch %d (best val mIoU %.4f)", out_dir, start, best_miou
        )
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[local_rank] if device.type == "cuda" else None
        )
    cw_d = cw.to(device)
    lr_factor(conf["lr_schedule"], 0, 1, conf["warmup_fraction"])  # an unknown schedule fails here
    steps_per_epoch = len(train_loader)
    total_steps = steps_per_epoch * conf["epochs"]

    for epoch in range(start, conf["epochs"]):
        sampler.set_epoch(epoch)
        train_ds.set_epoch(epoch)
        torch.manual_seed(
            conf["seed"] * 1000003 + epoch + 1
        )  # dropout: a resumed run matches a straight one
        net.train()
        t0, seen, loss_sum, kd_sum = time.perf_counter(), 0, 0.0, 0.0
        bar = tqdm(
            train_loader,
            desc=f"epoch {epoch + 1}/{conf['epochs']}",
            unit="batch",
            disable=rank != 0,
            leave=False,
        )
        for i, batch in enumerate(bar):
            step = epoch * steps_per_epoch + i
            for group in opt.param_groups:
                group["lr"] = conf["lr"] * lr_factor(
                    conf["lr_schedule"], step, total_steps, conf["warmup_fraction"]
                )
            x, y = batch[0].to(device, non_blocking=True), batch[1].to(device, non_blocking=True)
            with _autocast(conf, device):
                logits = net(models.normalize(x))
            loss = F.cross_entropy(logits.float(), y, weight=cw_d, ignore_index=tx.IGNORE)
            if len(batch) == 3:  # soft labels (train.distill)
                t = float(kd["temperature"])
                kd_loss = distillation_loss(logits, batch[2].to(device), y, cw_d, t)
                loss = loss + float(kd["weight"]) * t * t * kd_loss
            if not torch.isfinite(loss):
                if (y != tx.IGNORE).any():
                    raise FloatingPointError(f"train: non-finite loss at epoch {epoch + 1}")
                continue  # a batch of only ignore pixels has no loss (0/0)
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
            seen += x.shape[0]
            loss_value = float(loss.detach())
            loss_sum += loss_value * x.shape[0]
            if len(batch) == 3:
                kd_sum += float(kd_loss.detach()) * x.shape[0]
            bar.set_postfix(loss=f"{loss_value:.3f}")
        dt = time.perf_counter() - t0
        t_val = time.perf_counter()
        cm = evaluate_loader(model, val_loader, device, conf, world)
        val_dt = time.perf_counter() - t_val
        sc = metrics.scores(cm)
        miou = sc["mean"]["iou"] or 0.0
        rec = {
            "epoch": epoch + 1,
            "loss": loss_sum / max(1, seen),
            **({"kd_loss": kd_sum / max(1, seen)} if kd["teacher"] else {}),
            "val_miou": miou,
            "val_pixel_accuracy": sc["pixel_accuracy"],
            "images_per_s": seen * world / dt if dt else None,
            "precision": precision,
            "train_seconds": round(dt, 2),
            "val_seconds": round(val_dt, 2),
        }
        history.append(rec)
        improved = miou > best_miou
        if improved:
            best_miou = miou
        if rank == 0:
            logger.info(
                "epoch %d/%d: loss %.4f, val mIoU %.4f%s, %.1f img/s",
                epoch + 1,
                conf["epochs"],
                rec["loss"],
                miou,
                " (best)" if improved else "",
                rec["images_per_s"] or math.nan,
            )
            if improved:
                _save(
                    {
                        "model": model.state_dict(),
                        "conf": conf,
                        "epoch": epoch + 1,
                        "val_miou": miou,
                        "digest": digest,
                    },
                    best,
                )
                _write_json(
                    out_dir / "val_metrics.json",
                    {"epoch": epoch + 1, **sc, "confusion": cm.tolist()},
                )
            _save(
                {
                    "model": model.state_dict(),
                    "optimizer": opt.state_dict(),
                    "scaler": scaler.state_dict(),
                    "epoch": epoch + 1,
                    "best_miou": best_miou,
                    "history": json.dumps(history),
                    "class_weights": cw,
                    "conf": conf,
                    "digest": digest,
                },
                last,
            )
            _write_json(out_dir / "history.json", history)
        if world > 1:
            torch.distributed.barrier()
    return best
