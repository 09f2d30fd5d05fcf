"""DeepLabV3+ and its encoders, written out in plain torch.

lightsout used to build these through segmentation-models-pytorch, which pulls timm, torchvision and
with them a CUDA build of torch (5.5 GB on disk). Written here, the whole stack runs on the CPU
build of torch, and a user can read the network the paper trains in one file.

- ``DeepLabV3Plus`` (Chen et al., ECCV 2018): an encoder's deepest features go through atrous
  spatial pyramid pooling (ASPP: a 1x1 branch, three separable 3x3 branches at dilations 12/24/36
  or ``aspp_rates``, image pooling) and a separable 3x3 convolution, are upsampled to the stride-4 features, joined with
  a 48-channel projection of those, refined by another separable 3x3 convolution and classified
  per pixel; the logits are upsampled bilinearly to the input size.
- Encoders, each returning ``(stride-4 features, deepest features)``:

  - ``mit_b0`` ... ``mit_b5``: the Mix Transformer of SegFormer (Xie et al., NeurIPS 2021), the
    paper's encoder family: overlapping patch embeddings, efficient self-attention with spatial
    reduction (ratios 8/4/2/1), Mix-FFN with a depthwise 3x3 convolution. Stride 32 (a transformer
    stage cannot be dilated).
  - ``mobilenet_v2`` (Sandler et al., CVPR 2018) and ``resnet18`` (He et al., CVPR 2016), their
    last stride replaced by dilation 2 as DeepLab does: stride 16.

Parameter names follow the reference implementations (torchvision for MobileNetV2 and ResNet-18,
the SegFormer release for MiT), so an ImageNet state dict of those layouts loads into ``encoder``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

#: MiT variants: (embedding dims, depths) per stage; heads 1/2/5/8, MLP ratio 4, SR 8/4/2/1 for all.
MIT_VARIANTS = {
    "mit_b0": ((32, 64, 160, 256), (2, 2, 2, 2)),
    "mit_b1": ((64, 128, 320, 512), (2, 2, 2, 2)),
    "mit_b2": ((64, 128, 320, 512), (3, 4, 6, 3)),
    "mit_b3": ((64, 128, 320, 512), (3, 4, 18, 3)),
    "mit_b4": ((64, 128, 320, 512), (3, 8, 27, 3)),
    "mit_b5": ((64, 128, 320, 512), (3, 6, 40, 3)),
}
ENCODERS = (*MIT_VARIANTS, "mobilenet_v2", "resnet18")


def conv_bn_act(
    cin: int,
    cout: int,
    k: int,
    stride: int = 1,
    groups: int = 1,
    dilation: int = 1,
    act: type[nn.Module] | None = nn.ReLU,
) -> nn.Sequential:
    """Conv (no bias) -> BatchNorm -> activation, as ``nn.Sequential`` (names 0, 1, 2)."""
    pad = dilation * (k - 1) // 2
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cout, k, stride, pad, dilation=dilation, groups=groups, bias=False),
        nn.BatchNorm2d(cout),
    ]
    if act is not None:
        layers.append(act(inplace=True))
    return nn.Sequential(*layers)


# --- MobileNetV2 --------------------------------------------------------------------------------


class InvertedResidual(nn.Module):
    """MobileNetV2 block: 1x1 expansion, depthwise 3x3, linear 1x1 projection; residual when the
    shape is kept."""

    def __init__(self, cin: int, cout: int, stride: int, expand: int, dilation: int = 1) -> None:
        super().__init__()
        hidden = cin * expand
        layers: list[nn.Module] = []
        if expand != 1:
            layers.append(conv_bn_act(cin, hidden, 1, act=nn.ReLU6))
        layers += [
            conv_bn_act(hidden, hidden, 3, stride, groups=hidden, dilation=dilation, act=nn.ReLU6),
            nn.Conv2d(hidden, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
        ]
        self.conv = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv(x) if self.residual else self.conv(x)


class MobileNetV2Encoder(nn.Module):
    """MobileNetV2 features (``features.0`` ... ``features.18``), output stride 16."""

    # (expansion t, channels c, repeats n, stride s), from the paper's Table 2
    SETTINGS = ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1),
                (6, 160, 3, 2), (6, 320, 1, 1))  # fmt: skip

    def __init__(self, in_channels: int) -> None:
        super().__init__()
        layers: list[nn.Module] = [conv_bn_act(in_channels, 32, 3, 2, act=nn.ReLU6)]
        cin, stride, dilation = 32, 2, 1
        for t, c, n, s in self.SETTINGS:
            for i in range(n):
                step = s if i == 0 else 1
                if step == 2 and stride == 16:  # the last downsampling becomes dilation
                    step, dilation = 1, 2
                stride *= step
                layers.append(InvertedResidual(cin, c, step, t, dilation))
                cin = c
            if c == 24:
                self.low_index = len(layers) - 1
        layers.append(conv_bn_act(cin, 1280, 1, act=nn.ReLU6))
        self.features = nn.Sequential(*layers)
        self.channels = (24, 1280)
        self.reduction = 16
        self.apply(_init_cnn)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        low = None
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i == self.low_index:
                low = x
        return low, x


# --- ResNet-18 ----------------------------------------------------------------------------------


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convolutions and an identity (or 1x1 projection) shortcut."""

    def __init__(self, cin: int, cout: int, stride: int, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, dilation, dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, dilation, dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + (x if self.downsample is None else self.downsample(x)))


class ResNet18Encoder(nn.Module):
    """ResNet-18 without its classifier, ``layer4`` dilated: output stride 16."""

    def __init__(self, in_channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = nn.Sequential(BasicBlock(64, 64, 1), BasicBlock(64, 64, 1))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128, 1))
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 2), BasicBlock(256, 256, 1))
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 1, 2), BasicBlock(512, 512, 1, 2))
        self.channels = (64, 512)
        self.reduction = 16
        self.apply(_init_cnn)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        low = self.layer1(self.maxpool(self.relu(self.bn1(self.conv1(x)))))
        return low, self.layer4(self.layer3(self.layer2(low)))


def _init_cnn(m: nn.Module) -> None:
    """The reference CNNs' initialisation: fan-out He normal convolutions, unit BatchNorm. (torch's
    default conv init is a third of the variance, and a network trained from scratch feels it.)"""
    if isinstance(m, nn.Conv2d):
        nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.BatchNorm2d):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)


# --- Mix Transformer (SegFormer) ----------------------------------------------------------------


class OverlapPatchEmbed(nn.Module):
    """A strided convolution whose patches overlap, then LayerNorm: (B, C, H, W) -> (B, N, D)."""

    def __init__(self, cin: int, dim: int, patch: int, stride: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(cin, dim, patch, stride, patch // 2)
        self.norm = nn.LayerNorm(dim, eps=1e-6)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, int, int]:
        x = self.proj(x)
        h, w = x.shape[2:]
        return self.norm(x.flatten(2).transpose(1, 2)), h, w


class EfficientAttention(nn.Module):
    """Multi-head self-attention whose keys and values come from the tokens reduced by a strided
    convolution of ratio ``sr`` (N -> N / sr^2): the cost that makes MiT affordable at stride 4."""

    def __init__(self, dim: int, heads: int, sr: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        self.sr_ratio = sr
        if sr > 1:
            self.sr = nn.Conv2d(dim, dim, sr, sr)
            self.norm = nn.LayerNorm(dim, eps=1e-5)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        b, n, d = x.shape
        q = self.q(x).view(b, n, self.heads, d // self.heads).transpose(1, 2)
        kv = x
        if self.sr_ratio > 1:
            kv = self.sr(x.transpose(1, 2).reshape(b, d, h, w)).flatten(2).transpose(1, 2)
            kv = self.norm(kv)
        k, v = self.kv(kv).view(b, -1, 2, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class DWConv(nn.Module):
    """The depthwise 3x3 convolution inside Mix-FFN (it gives MiT its positional information)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, 3, 1, 1, groups=dim)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        b, n, d = x.shape
        return self.dwconv(x.transpose(1, 2).reshape(b, d, h, w)).flatten(2).transpose(1, 2)


class MixFFN(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.dwconv = DWConv(hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        return self.fc2(self.act(self.dwconv(self.fc1(x), h, w)))


class MiTBlock(nn.Module):
    """Pre-norm transformer block; residual branches dropped per sample with probability
    ``drop_path`` while training (stochastic depth)."""

    def __init__(self, dim: int, heads: int, sr: int, drop_path: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = EfficientAttention(dim, heads, sr)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = MixFFN(dim, 4 * dim)
        self.drop_path = drop_path

    def _drop(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.drop_path == 0.0:
            return x
        keep = 1.0 - self.drop_path
        mask = x.new_empty(x.shape[0], 1, 1).bernoulli_(keep)
        return x * mask / keep

    def forward(self, x: torch.Tensor, h: int, w: int) -> torch.Tensor:
        x = x + self._drop(self.attn(self.norm1(x), h, w))
        return x + self._drop(self.mlp(self.norm2(x), h, w))


class MiTEncoder(nn.Module):
    """Mix Transformer: four stages at strides 4/8/16/32 (``patch_embed{i}``, ``block{i}``,
    ``norm{i}``, i = 1..4); returns the stride-4 and stride-32 feature maps."""

    HEADS, SR = (1, 2, 5, 8), (8, 4, 2, 1)

    def __init__(self, in_channels: int, variant: str, drop_path_rate: float = 0.1) -> None:
        super().__init__()
        dims, depths = MIT_VARIANTS[variant]
        rates = torch.linspace(0, drop_path_rate, sum(depths)).tolist()
        cin, start = in_channels, 0
        for i in range(4):
            patch, stride = (7, 4) if i == 0 else (3, 2)
            setattr(self, f"patch_embed{i + 1}", OverlapPatchEmbed(cin, dims[i], patch, stride))
            blocks = [
                MiTBlock(dims[i], self.HEADS[i], self.SR[i], rates[start + j])
                for j in range(depths[i])
            ]
            setattr(self, f"block{i + 1}", nn.ModuleList(blocks))
            setattr(self, f"norm{i + 1}", nn.LayerNorm(dims[i], eps=1e-6))
            cin, start = dims[i], start + depths[i]
        self.channels = (dims[0], dims[3])
        self.reduction = 32
        self.apply(_init_mit)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        low = None
        for i in range(1, 5):
            x, h, w = getattr(self, f"patch_embed{i}")(x)
            for block in getattr(self, f"block{i}"):
                x = block(x, h, w)
            x = getattr(self, f"norm{i}")(x)
            x = x.transpose(1, 2).reshape(x.shape[0], -1, h, w)
            if i == 1:
                low = x
        return low, x


def _init_mit(m: nn.Module) -> None:
    """SegFormer's initialisation: truncated normal (std 0.02) linears, fan-out normal convs."""
    if isinstance(m, nn.Linear):
        nn.init.trunc_normal_(m.weight, std=0.02)
        nn.init.zeros_(m.bias)
    elif isinstance(m, nn.LayerNorm):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)
    elif isinstance(m, nn.Conv2d):
        fan_out = m.kernel_size[0] * m.kernel_size[1] * m.out_channels // m.groups
        nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / fan_out))
        if m.bias is not None:
            nn.init.zeros_(m.bias)


# --- DeepLabV3+ ---------------------------------------------------------------------------------


def separable(cin: int, cout: int, dilation: int = 1) -> nn.Sequential:
    """Depthwise 3x3 (dilated) then pointwise 1x1, BatchNorm, ReLU."""
    return nn.Sequential(
        nn.Conv2d(cin, cin, 3, 1, dilation, dilation, groups=cin, bias=False),
        *conv_bn_act(cin, cout, 1),
    )


class ASPP(nn.Module):
    """Atrous spatial pyramid pooling: five parallel branches, concatenated and projected."""

    def __init__(self, cin: int, cout: int = 256, rates: tuple[int, ...] = (12, 24, 36)) -> None:
        super().__init__()
        self.branches = nn.ModuleList(
            [conv_bn_act(cin, cout, 1), *(separable(cin, cout, r) for r in rates)]
        )
        self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), *conv_bn_act(cin, cout, 1))
        self.project = nn.Sequential(
            *conv_bn_act(cout * (len(rates) + 2), cout, 1), nn.Dropout(0.5)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = F.interpolate(self.pool(x), size=x.shape[2:], mode="bilinear", align_corners=False)
        return self.project(torch.cat([b(x) for b in self.branches] + [pooled], 1))


def aspp_rates_for(encoder: str, input_size: int) -> tuple[int, int, int]:
    """ASPP dilations for a network trained on ``input_size`` px crops (as the network sees them).

    DeepLabV3 chose dilations 6/12/18 for 513 px crops at output stride 16, that is 33x33
    features; these are the same fractions of this crop's feature map (``input_size`` over the
    encoder's stride), rounded, at least 1 and increasing. 128 px at stride 16 (8x8 features): (1, 3, 4); 512 px MiT at stride 32: (3, 6, 9).
    """
    reduction = 32 if encoder in MIT_VARIANTS else 16
    feat = max(1.0, input_size / reduction)
    rates: list[int] = []
    for r in (6, 12, 18):
        rates.append(max(round(r * feat / 33), rates[-1] + 1 if rates else 1))
    return tuple(rates)


def check_input_scale(input_scale: float) -> float:
    """``input_scale`` as a float; raises ValueError outside (0, 1]."""
    if not 0.0 < input_scale <= 1.0:
        raise ValueError(f"model.input_scale must be in (0, 1], got {input_scale}")
    return float(input_scale)


class DeepLabV3Plus(nn.Module):
    """DeepLabV3+ over one of ``ENCODERS``.

    ``forward(x)``: (B, in_channels, H, W) normalised images -> (B, classes, H, W) logits. Any H
    and W work (each stage's output is resized to the next one's), but a side that is a multiple of
    ``reduction`` (the encoder's output stride: 16, or 32 for MiT) keeps every pixel aligned.

    ``input_scale`` (0 < s <= 1): the network runs on the image resampled by ``s`` (bilinear,
    antialiased), and its logits come back at ``H x W``. So a class map keeps the frame's size
    while each pixel of the network sees ``1 / s`` pixels of ground: more context for the same
    compute, at the cost of boundaries located to ``1 / s`` pixels. No weights depend on it.

    ``aspp_rates``: the dilations of the ASPP's three separable branches (no weight shapes depend
    on them). A tap further than the feature map reaches only padding: trained on crops whose
    features are smaller than the rates, a branch learns its centre tap alone
    (``aspp_rates_for``).
    """

    def __init__(
        self,
        encoder: str,
        in_channels: int,
        classes: int,
        input_scale: float = 1.0,
        aspp_rates: tuple[int, ...] = (12, 24, 36),
    ) -> None:
        super().__init__()
        self.input_scale = check_input_scale(input_scale)
        if not aspp_rates or any(int(r) != r or r < 1 for r in aspp_rates):
            raise ValueError(f"model.aspp_rates must be positive integers, got {aspp_rates}")
        if encoder in MIT_VARIANTS:
            self.encoder: nn.Module = MiTEncoder(in_channels, encoder)
        elif encoder == "mobilenet_v2":
            self.encoder = MobileNetV2Encoder(in_channels)
        elif encoder == "resnet18":
            self.encoder = ResNet18Encoder(in_channels)
        else:
            raise ValueError(f"unknown encoder {encoder!r}; known: {', '.join(ENCODERS)}")
        low_ch, deep_ch = self.encoder.channels
        self.reduction = self.encoder.reduction
        # the ASPP output is refined once at the encoder's stride and once after the join, at
        # stride 4 (one refinement at each scale costs a quarter of two at stride 4)
        self.aspp = nn.Sequential(
            ASPP(deep_ch, rates=tuple(int(r) for r in aspp_rates)), separable(256, 256)
        )
        self.low_project = conv_bn_act(low_ch, 48, 1)
        self.refine = separable(256 + 48, 256)
        self.head = nn.Conv2d(256, classes, 1)  # the decoder keeps torch's default init

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[2:]
        if self.input_scale != 1.0:
            size = (max(16, round(h * self.input_scale)), max(16, round(w * self.input_scale)))
            x = F.interpolate(x.float(), size=size, mode="bilinear", antialias=True)
        low, deep = self.encoder(x)
        deep = F.interpolate(
            self.aspp(deep), size=low.shape[2:], mode="bilinear", align_corners=False
        )
        logits = self.head(self.refine(torch.cat([deep, self.low_project(low)], 1)))
        return F.interpolate(logits, size=(h, w), mode="bilinear", align_corners=False)
