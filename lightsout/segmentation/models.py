"""DeepLabV3+ segmentation models (teacher and student); the networks are in ``nets``.

Presets (``confs``), all DeepLabV3+ with 8 output classes:

- ``mit_b5``: the paper's model (MiT-B5 encoder, 512x512 input). ~83 M parameters; GPU.
- ``resnet18``: CPU preset, 256x256.
- ``mobilenet_v2``: CPU preset, 256x256, the fastest here.
- ``mit_b0``: CPU preset with the paper's encoder family, 256x256.

Config keys: ``encoder`` (one of ``nets.ENCODERS``: ``mit_b0`` ... ``mit_b5``, ``mobilenet_v2``,
``resnet18``), ``in_channels`` (3 = RGB teacher, 1 = thermal
student), ``num_classes``, ``input_size`` (the training crop's side as the network sees it, in
pixels), ``input_scale`` (0 < s <= 1: the network runs on images resampled by ``s`` and returns
logits at their own size, so a training crop covers ``input_size / s`` pixels of a tile; 1 = native
resolution), ``aspp_rates`` (the ASPP's three dilations, default DeepLab's 12/24/36; ``auto``:
scaled to the training crop's feature map, ``nets.aspp_rates_for``), ``encoder_weights_path``
(a local ``.pth``/``.safetensors`` state dict of ImageNet weights for the encoder, in the
torchvision layout for MobileNetV2/ResNet-18 or the SegFormer layout for MiT; null = train from
scratch). Nothing here can reach a network: there is no hub to ask.

The model contract: ``forward(x)`` takes (B, in_channels, H, W) float images normalised by
``normalize`` and returns (B, num_classes, H, W) logits; callers pad H and W to multiples of 16.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from .. import taxonomy as tx
from ..config import merge_conf
from .nets import DeepLabV3Plus, aspp_rates_for

logger = logging.getLogger(__name__)

default_conf = {
    "encoder": "mit_b5",
    "in_channels": 3,
    "num_classes": tx.NUM_CLASSES,
    "input_size": 512,
    "input_scale": 1.0,
    "aspp_rates": [12, 24, 36],
    "encoder_weights_path": None,
}

confs = {
    "mit_b5": {"encoder": "mit_b5", "input_size": 512},
    "resnet18": {"encoder": "resnet18", "input_size": 256},
    "mobilenet_v2": {"encoder": "mobilenet_v2", "input_size": 256},
    "mit_b0": {"encoder": "mit_b0", "input_size": 256},
}

#: ImageNet statistics for RGB; thermal (one channel) uses a neutral 0.5 / 0.25.
RGB_MEAN, RGB_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
GREY_MEAN, GREY_STD = (0.5,), (0.25,)


#: ``precision`` values of training and inference: ``auto`` (mixed precision where it is fast),
#: ``fp32``, ``bf16`` (bf16 autocast even where it is emulated)
PRECISIONS = ("auto", "fp32", "bf16")


def cpu_has_fast_bf16() -> bool:
    """Whether oneDNN runs bf16 on this CPU natively (AVX-512 or AMX; torch's own test).

    Where it does not (an AVX2-only CPU, such as most laptops' and some cloud AMD EPYCs), bf16
    autocast is emulated: session 29's AVX2 AMD EPYC trained the default teacher's MobileNetV2 at
    2.1 images/s in bf16 against 21.7 in fp32 (``lightsout bench train --preset cpu --size 128
    --batch 8 --precision both``).
    """
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a torch without oneDNN
        return False


def autocast_dtype(device: torch.device, precision: str = "auto") -> torch.dtype | None:
    """The autocast dtype of ``precision`` on ``device``, or None for plain fp32.

    ``auto``: fp16 on CUDA (with a GradScaler in training), bf16 on a CPU with fast bf16
    (``cpu_has_fast_bf16``), fp32 on any other CPU. ``bf16``: bf16 everywhere. ``fp32``: none.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "fp32":
        return None
    if precision == "bf16":
        return torch.bfloat16
    if device.type == "cuda":
        return torch.float16
    return torch.bfloat16 if device.type == "cpu" and cpu_has_fast_bf16() else None


def autocast(device: torch.device, precision: str = "auto") -> torch.autocast:
    """``torch.autocast`` for ``precision`` on ``device`` (``autocast_dtype``; disabled = fp32)."""
    dtype = autocast_dtype(device, precision)
    if dtype is None:
        return torch.autocast(device.type, enabled=False)
    return torch.autocast(device.type, dtype=dtype)


def precision_name(device: torch.device, precision: str = "auto") -> str:
    """What ``precision`` runs as on ``device``: ``fp32``, ``bf16-autocast`` or ``fp16-amp``."""
    dtype = autocast_dtype(device, precision)
    if dtype is None:
        return "fp32"
    return "fp16-amp" if dtype == torch.float16 else "bf16-autocast"


def model_conf(preset: str | None = None, overrides: dict | None = None) -> dict:
    """Resolve a model config: defaults, then preset ``preset`` (a key of ``confs``), then overrides."""
    conf = dict(default_conf)
    if preset is not None:
        if preset not in confs:
            raise KeyError(f"unknown model preset {preset!r}; known: {sorted(confs)}")
        conf = merge_conf(conf, confs[preset], "model")
    return merge_conf(conf, overrides, "model")


def build_model(conf: dict, quiet: bool = False) -> torch.nn.Module:
    """Build DeepLabV3+ from a resolved model config (see the module docstring).

    Raises:
        FileNotFoundError: ``encoder_weights_path`` given but missing.
        ValueError: ``in_channels`` not 1 or 3, an unknown encoder, ``input_scale`` outside (0, 1],
            or weights that do not fit it.
    """
    conf = merge_conf(default_conf, conf, "model")
    if conf["in_channels"] not in (1, 3):
        raise ValueError(
            f"model.in_channels must be 1 (thermal) or 3 (RGB), got {conf['in_channels']}"
        )
    rates = conf["aspp_rates"]
    if rates == "auto":
        rates = aspp_rates_for(conf["encoder"], int(conf["input_size"]))
    elif not isinstance(rates, (list, tuple)):
        raise ValueError(f"model.aspp_rates must be 'auto' or a list of dilations, got {rates!r}")
    model = DeepLabV3Plus(
        conf["encoder"],
        conf["in_channels"],
        conf["num_classes"],
        float(conf["input_scale"]),
        tuple(rates),
    )
    path = conf["encoder_weights_path"]
    if path:
        _load_encoder_weights(model, Path(path), conf["in_channels"])
        logger.info("model: DeepLabV3+/%s, encoder initialised from %s", conf["encoder"], path)
    elif not quiet:
        logger.info(
            "model: DeepLabV3+/%s trained from scratch (no local ImageNet weights given)",
            conf["encoder"],
        )
    return model


def _load_encoder_weights(model: torch.nn.Module, path: Path, in_channels: int) -> None:
    if not path.exists():
        raise FileNotFoundError(f"model.encoder_weights_path: {path} does not exist")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path))
    else:
        state = torch.load(path, map_location="cpu", weights_only=True)
    state = state.get("state_dict", state) if isinstance(state, dict) else state
    enc = model.encoder.state_dict()
    state = _rgb_to_grey_filters(state, enc, in_channels)
    missing, unexpected = model.encoder.load_state_dict(state, strict=False)
    if len(missing) > 0.5 * len(enc):
        raise ValueError(
            f"{path}: {len(missing)} of {len(enc)} encoder tensors missing; wrong encoder?"
        )
    logger.info(
        "encoder weights %s: %d missing, %d unexpected keys", path, len(missing), len(unexpected)
    )


def init_from_checkpoint(model: torch.nn.Module, path: str | Path, in_channels: int) -> None:
    """Initialise ``model`` from a lightsout checkpoint of the same architecture (e.g. the student
    from the RGB teacher): the RGB filters of the first convolution are summed into one channel for
    a one-channel model, as for ImageNet weights; every other tensor must match in name and shape.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: not a lightsout checkpoint, or another architecture (names the first mismatch).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"train.init_checkpoint: {path} does not exist")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ckpt, dict) or "model" not in ckpt:
        raise ValueError(
            f"train.init_checkpoint: {path} is not a lightsout checkpoint (no 'model')"
        )
    own = model.state_dict()
    state = _rgb_to_grey_filters(dict(ckpt["model"]), own, in_channels)
    bad = sorted(set(own) ^ set(state)) or [k for k in own if own[k].shape != state[k].shape]
    if bad:
        raise ValueError(
            f"train.init_checkpoint: {path} is another architecture than {ckpt.get('conf', {}).get('model')!r}"
            f" expects here (first mismatch: {bad[0]})"
        )
    model.load_state_dict(state)
    logger.info("model: initialised from checkpoint %s", path)


def _rgb_to_grey_filters(state: dict, own: dict, in_channels: int) -> dict:
    """For a one-channel model, sum the RGB filters of its first convolution into one channel (the
    usual way to start a grey-input network from RGB weights); other tensors and three-channel models are left as they are."""
    if in_channels != 1:
        return state
    return {
        k: v.sum(1, keepdim=True)
        if k in own and v.ndim == 4 and v.shape[1] == 3 and own[k].shape[1] == 1
        else v
        for k, v in state.items()
    }


def normalize(images: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) uint8 or [0, 1] float -> normalised float (ImageNet stats for C=3)."""
    x = images.float()
    if images.dtype == torch.uint8:
        x = x / 255.0
    c = x.shape[1]
    mean, std = (RGB_MEAN, RGB_STD) if c == 3 else (GREY_MEAN * c, GREY_STD * c)
    m = torch.tensor(mean, device=x.device).view(1, c, 1, 1)
    s = torch.tensor(std, device=x.device).view(1, c, 1, 1)
    return (x - m) / s


def to_tensor_image(img: np.ndarray, in_channels: int) -> torch.Tensor:
    """(H, W) or (H, W, 3) uint8 -> (in_channels, H, W) uint8 tensor (RGB -> grey if needed).

    Raises:
        ValueError: a grey image given to an RGB model.
    """
    if img.ndim == 2:
        if in_channels == 3:
            raise ValueError("a one-band image was given to a 3-channel (RGB) model")
        return torch.from_numpy(np.ascontiguousarray(img))[None]
    if in_channels == 1:
        grey = (
            img[..., :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
        ).round()
        return torch.from_numpy(grey.clip(0, 255).astype(np.uint8))[None]
    return torch.from_numpy(np.ascontiguousarray(img[..., :3].transpose(2, 0, 1)))


def load_checkpoint(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[torch.nn.Module, dict]:
    """Load a checkpoint written by ``train.main`` (``weights_only=True``).

    Returns:
        (model in eval mode on ``device``, the checkpoint's resolved training config).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    for key in ("model", "conf"):
        if key not in ckpt:
            raise ValueError(f"{path}: not a lightsout checkpoint (no '{key}' entry)")
    mconf = dict(ckpt["conf"]["model"], encoder_weights_path=None)
    model = build_model(mconf, quiet=True)
    model.load_state_dict(ckpt["model"])
    return model.to(device).eval(), ckpt["conf"]
