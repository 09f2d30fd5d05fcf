"""DeepLabV3+ and its encoders (lightsout/segmentation/nets.py) against published references."""

from __future__ import annotations

import math

import pytest
import torch

from lightsout.segmentation import nets


def _params(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


class TestEncoders:
    # torchvision's MobileNetV2 (3,504,872) and ResNet-18 (11,689,512) less their ImageNet
    # classifiers (1280*1000+1000 and 512*1000+1000): the published architectures, exactly.
    @pytest.mark.parametrize(
        ("name", "expected"),
        [("mobilenet_v2", 3_504_872 - 1_281_000), ("resnet18", 11_689_512 - 513_000)],
    )
    def test_cnn_parameter_counts_match_the_reference_architectures(self, name, expected):
        assert _params(nets.DeepLabV3Plus(name, 3, 8).encoder) == expected

    # SegFormer (Xie et al. 2021), Table 1: encoder parameters in millions
    @pytest.mark.parametrize(
        ("name", "millions"),
        [("mit_b0", 3.4), ("mit_b1", 13.1), ("mit_b2", 24.2), ("mit_b5", 81.4)],
    )
    def test_mit_parameter_counts_match_segformer(self, name, millions):
        got = _params(nets.MiTEncoder(3, name)) / 1e6
        assert got == pytest.approx(millions, rel=0.03)

    @pytest.mark.parametrize(
        ("name", "stride"), [("mobilenet_v2", 16), ("resnet18", 16), ("mit_b0", 32)]
    )
    def test_feature_strides(self, name, stride):
        enc = nets.DeepLabV3Plus(name, 1, 8).encoder.eval()
        with torch.no_grad():
            low, deep = enc(torch.zeros(1, 1, 128, 96))
        assert low.shape[1:] == (enc.channels[0], 32, 24)
        assert deep.shape[1:] == (enc.channels[1], 128 // stride, 96 // stride)


class TestEfficientAttention:
    def test_matches_a_direct_softmax_attention(self):
        torch.manual_seed(0)
        dim, heads, sr, h, w = 32, 2, 2, 6, 8
        attn = nets.EfficientAttention(dim, heads, sr).eval()
        x = torch.randn(3, h * w, dim)
        with torch.no_grad():
            got = attn(x, h, w)
            # reference: reduce the token grid by an sr x sr patch projection, then plain attention
            grid = x.transpose(1, 2).reshape(3, dim, h, w)
            reduced = attn.norm(attn.sr(grid).flatten(2).transpose(1, 2))
            q = attn.q(x)
            k, v = attn.kv(reduced).chunk(2, dim=-1)
            d = dim // heads
            out = []
            for i in range(heads):
                s = slice(i * d, (i + 1) * d)
                weights = torch.softmax(q[..., s] @ k[..., s].transpose(1, 2) / math.sqrt(d), -1)
                out.append(weights @ v[..., s])
            want = attn.proj(torch.cat(out, -1))
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


class TestDeepLabV3Plus:
    @pytest.mark.parametrize("name", ["mobilenet_v2", "resnet18", "mit_b0"])
    def test_logits_have_the_input_size_for_any_side(self, name):
        model = nets.DeepLabV3Plus(name, 1, 8).eval()
        with torch.no_grad():
            for h, w in [(64, 64), (70, 90)]:
                assert model(torch.zeros(2, 1, h, w)).shape == (2, 8, h, w)

    @pytest.mark.parametrize("name", ["mobilenet_v2", "mit_b0"])
    def test_samples_do_not_mix_in_a_batch(self, name):
        # a reshape that confused batch and token axes would leak one image into another
        torch.manual_seed(1)
        model = nets.DeepLabV3Plus(name, 3, 8).eval()
        x = torch.randn(2, 3, 64, 64)
        with torch.no_grad():
            both = model(x)
            alone = model(x[1:])
        torch.testing.assert_close(both[1:], alone, rtol=1e-4, atol=1e-4)

    @pytest.mark.parametrize("name", ["mobilenet_v2", "resnet18", "mit_b0"])
    def test_every_parameter_gets_a_gradient(self, name):
        torch.manual_seed(2)
        model = nets.DeepLabV3Plus(name, 1, 4).train()
        model(torch.randn(2, 1, 64, 64)).square().mean().backward()
        dead = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.any()]
        assert dead == []

    def test_input_scale_runs_on_the_antialiased_halving(self):
        # at s = 1/2 the antialiased bilinear filter is a triangle stretched to 4 taps: output
        # pixel i averages input pixels 2i-1 .. 2i+2 with weights 1/8, 3/8, 3/8, 1/8 (hand-worked,
        # as PIL's bilinear reduction; checked away from the border, where the taps are cut)
        torch.manual_seed(4)
        model = nets.DeepLabV3Plus("mobilenet_v2", 3, 8, input_scale=0.5).eval()
        seen = []
        model.encoder.register_forward_pre_hook(lambda _, args: seen.append(args[0]))
        x = torch.randn(1, 3, 128, 96)
        with torch.no_grad():
            out = model(x)
        assert out.shape == (1, 8, 128, 96)
        taps = torch.tensor([1.0, 3.0, 3.0, 1.0]) / 8
        rows = sum(taps[k] * x[:, :, k + 1 : 125 + k : 2] for k in range(4))  # rows 1..62 of 64
        ref = sum(taps[k] * rows[..., k + 1 : 93 + k : 2] for k in range(4))  # cols 1..46 of 48
        torch.testing.assert_close(seen[0][:, :, 1:-1, 1:-1], ref)

    @pytest.mark.parametrize("scale", [0.0, -0.5, 1.5])
    def test_input_scale_outside_0_1_is_refused(self, scale):
        with pytest.raises(ValueError, match="input_scale"):
            nets.DeepLabV3Plus("mobilenet_v2", 3, 8, input_scale=scale)

    @staticmethod
    def _dilated_tap_grads(rates, size: int) -> list[torch.Tensor]:
        torch.manual_seed(5)
        model = nets.DeepLabV3Plus("mobilenet_v2", 1, 8, aspp_rates=rates).train()
        model(torch.randn(2, 1, size, size)).square().mean().backward()
        convs = [m for m in model.aspp[0].modules() if isinstance(m, torch.nn.Conv2d)]
        return [c.weight.grad for c in convs if c.dilation[0] > 1]

    def test_dilations_beyond_the_training_map_train_only_the_centre_tap(self):
        # a 128 px crop at stride 16 is an 8x8 feature map: at dilations 12/24/36 every tap but the
        # centre falls on zero padding, so their gradients are exactly zero; at the rates
        # aspp_rates_for gives that size, each kernel's off-centre taps learn
        off_centre = torch.ones(3, 3, dtype=torch.bool)
        off_centre[1, 1] = False
        for g in self._dilated_tap_grads((12, 24, 36), 128):
            assert g[:, :, off_centre].abs().max() == 0 and g[:, :, 1, 1].abs().max() > 0
        rates = nets.aspp_rates_for("mobilenet_v2", 128)
        assert rates == (1, 3, 4)
        grads = self._dilated_tap_grads(rates, 128)
        assert len(grads) == 2  # rate 1 is not dilated
        for g in grads:
            assert (g[:, :, off_centre].abs().amax(0).squeeze(0) > 0).all()

    def test_aspp_rates_for_follow_deeplab_fractions(self):
        # DeepLabV3: 6/12/18 for 33x33 features (its 513 px crops at stride 16)
        assert nets.aspp_rates_for("mobilenet_v2", 33 * 16) == (6, 12, 18)
        assert nets.aspp_rates_for("mit_b5", 512) == (3, 6, 9)  # stride 32: 16x16
        assert nets.aspp_rates_for("resnet18", 32) == (1, 2, 3)  # increasing, at least 1
        with pytest.raises(ValueError, match="aspp_rates"):
            nets.DeepLabV3Plus("mobilenet_v2", 3, 8, aspp_rates=(0, 2, 3))

    def test_unknown_encoder_is_refused_by_name(self):
        with pytest.raises(ValueError, match="unknown encoder 'vgg16'"):
            nets.DeepLabV3Plus("vgg16", 3, 8)

    def test_stochastic_depth_drops_whole_samples_and_keeps_the_mean(self):
        torch.manual_seed(3)
        block = nets.MiTBlock(16, 1, 1, drop_path=0.25)
        ones = torch.ones(4000, 3, 2)
        block.train()
        out = block._drop(ones)
        per_sample = out[:, 0, 0]
        # each sample's branch is dropped whole (0) or kept and scaled by 1 / 0.75
        assert torch.all(out == per_sample[:, None, None])
        kept = torch.isclose(per_sample, torch.tensor(1 / 0.75))
        assert torch.all(kept | (per_sample == 0))
        assert float((per_sample == 0).float().mean()) == pytest.approx(0.25, abs=0.03)
        assert float(out.mean()) == pytest.approx(1.0, abs=0.05)
        block.eval()
        assert torch.equal(block._drop(ones), ones)
