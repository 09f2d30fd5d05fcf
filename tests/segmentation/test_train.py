"""Training, resume, checkpoints, evaluation, the confusion file and inference on tiny seeded data."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from lightsout import taxonomy as tx
from lightsout.config import ConfigError
from lightsout.segmentation import aggregate, evaluate, infer, models, train

from .helpers import random_index_label, write_png

#: class -> a distinct colour, so a tiny model can learn the mapping in a few steps
COLOURS = {1: (230, 200, 40), 2: (120, 120, 120), 4: (20, 90, 30), 6: (30, 60, 220)}
TINY = {
    "model": {"encoder": "mobilenet_v2", "input_size": 64},
    "batch_size": 4,
    "lr": 3e-3,
    "samples_per_epoch": 96,
    "epochs": 3,
    "precision": "fp32",
    "bn_momentum": None,
}


def _synthetic_flight(root, n=6, size=(96, 128), seed=0):
    rng = np.random.default_rng(seed)
    (root / "flight.yaml").parent.mkdir(parents=True, exist_ok=True)
    (root / "flight.yaml").write_text("name: synthetic\n")
    for i in range(n):
        lab = random_index_label(size, list(COLOURS), seed * 100 + i)
        img = np.array([COLOURS[c] for c in range(8) if c in COLOURS], np.uint8)
        lut = np.zeros((256, 3), np.uint8)
        for c, col in COLOURS.items():
            lut[c] = col
        img = (
            (lut[lab].astype(np.int16) + rng.normal(0, 12, (*size, 3)))
            .clip(0, 255)
            .astype(np.uint8)
        )
        write_png(root / f"images/rgb/{i:06d}.png", img)
        write_png(root / f"truth/labels/rgb/{i:06d}.png", lab)
    return root


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("seg_train")
    fl = _synthetic_flight(root / "flight")
    agg = aggregate.main(
        {"tile_size": 64, "expected_sources": ["twin"], "val_fraction": 0.3},
        {"twin": fl},
        root / "agg",
    )
    return root, fl, agg


@pytest.fixture(scope="module")
def trained(data):
    root, _, agg = data
    best = train.main(TINY, agg, root / "run")
    return best


class TestTrain:
    def test_checkpoint_and_history(self, trained):
        run = trained.parent
        hist = json.loads((run / "history.json").read_text())
        assert [h["epoch"] for h in hist] == [1, 2, 3]
        assert all(np.isfinite(h["loss"]) for h in hist)
        assert all(h["train_seconds"] > 0 and h["val_seconds"] > 0 for h in hist)
        ckpt = torch.load(trained, map_location="cpu", weights_only=True)
        assert ckpt["epoch"] in (1, 2, 3) and ckpt["val_miou"] == max(h["val_miou"] for h in hist)
        model, conf = models.load_checkpoint(trained)
        assert conf["model"]["encoder"] == "mobilenet_v2"
        with torch.no_grad():
            y = model(models.normalize(torch.zeros(1, 3, 64, 64, dtype=torch.uint8)))
        assert y.shape == (1, tx.NUM_CLASSES, 64, 64)

    def test_num_threads_is_the_runs_own(self, trained, data):
        # a finished run returns at once, after setting its threads: the caller's come back
        threads = torch.get_num_threads()
        assert train.main(dict(TINY, num_threads=1), data[2], trained.parent) == trained
        assert torch.get_num_threads() == threads

    def test_learns_the_colour_mapping(self, trained, data):
        # far above the 25% chance of 4 equally frequent classes, after only 72 steps: 95.7% on
        # one thread, 93.8% on two (session 11). At 36 steps it was 58.9% or 76.7% by the thread
        # count alone: BatchNorm's running statistics still lagged, and the test sat on its edge.
        metrics = json.loads((trained.parent / "val_metrics.json").read_text())
        assert metrics["pixel_accuracy"] > 0.8

    def test_input_scale_crops_more_of_the_tile_and_keeps_the_frame_size(self, data, tmp_path):
        # at input_scale 1/2 a crop covers input_size / (1/2) tile pixels; the checkpoint carries
        # the scale, so inference gives class maps at the frame's own size
        _, fl, agg = data
        conf = dict(TINY, model=dict(TINY["model"], input_scale=0.5), epochs=1, samples_per_epoch=8)
        assert train.crop_side(conf["model"]) == 128
        ds = train.TileDataset(agg, "train", 3, train.crop_side(conf["model"]), True)
        assert ds[0][0].shape == (3, 128, 128)
        best = train.main(conf, agg, tmp_path / "run")
        model, ck = models.load_checkpoint(best)
        assert ck["model"]["input_scale"] == 0.5 and model.input_scale == 0.5
        out = infer.main({}, best, fl / "images/rgb", tmp_path / "seg")
        lab = cv2.imread(str(out / "labels/000000.png"), cv2.IMREAD_UNCHANGED)
        assert lab.shape == (96, 128)

    def test_aspp_rates_auto_is_kept_in_the_checkpoint(self, data, tmp_path):
        from lightsout.segmentation.nets import aspp_rates_for

        _, _, agg = data
        conf = dict(
            TINY, model=dict(TINY["model"], aspp_rates="auto"), epochs=1, samples_per_epoch=4
        )
        model, ck = models.load_checkpoint(train.main(conf, agg, tmp_path / "run"))
        dil = [m.dilation[0] for m in model.aspp[0].branches.modules()
               if isinstance(m, torch.nn.Conv2d) and m.kernel_size == (3, 3)]  # fmt: skip
        assert ck["model"]["aspp_rates"] == "auto"
        assert tuple(dil) == aspp_rates_for(TINY["model"]["encoder"], TINY["model"]["input_size"])
        with pytest.raises(ValueError, match="aspp_rates"):
            models.build_model(dict(TINY["model"], aspp_rates="wide"), quiet=True)

    def test_resume_matches_straight_run(self, data, tmp_path):
        _, _, agg = data
        conf = dict(TINY, epochs=1, samples_per_epoch=4)
        train.main(conf, agg, tmp_path / "a")
        train.main(dict(conf, epochs=2), agg, tmp_path / "a")  # resumed: epochs may grow
        train.main(dict(conf, epochs=2), agg, tmp_path / "b")
        a = torch.load(tmp_path / "a/last.pt", weights_only=True)["model"]
        b = torch.load(tmp_path / "b/last.pt", weights_only=True)["model"]
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6, msg=k)

    def test_cosine_resume_matches_straight_run(self, data, tmp_path):
        # the schedule is a function of the global step, so an interrupted run picks it up exactly
        _, _, agg = data
        conf = dict(TINY, epochs=2, samples_per_epoch=8, lr_schedule="cosine")
        train.main(dict(conf, epochs=1), agg, tmp_path / "a")
        train.main(conf, agg, tmp_path / "a")
        train.main(conf, agg, tmp_path / "b")
        a = torch.load(tmp_path / "a/last.pt", weights_only=True)["model"]
        b = torch.load(tmp_path / "b/last.pt", weights_only=True)["model"]
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6, msg=k)

    def test_lr_factor(self):
        total, frac = 100, 0.05
        f = [train.lr_factor("cosine", s, total, frac) for s in range(total)]
        assert f[0] == pytest.approx(1 / 5) and f[4] == pytest.approx(1.0)  # linear warm-up
        assert all(a >= b for a, b in zip(f[4:-1], f[5:], strict=True))  # then never increases
        assert f[-1] == pytest.approx(0.0, abs=1e-12)
        mid = 4 + (total - 1 - 5) // 2 + 1  # p = 0.5 half-way through the decay
        assert f[mid] == pytest.approx(0.5, abs=0.02)
        assert train.lr_factor("constant", 57, total, frac) == 1.0
        with pytest.raises(ValueError, match="lr_schedule"):
            train.lr_factor("linear", 0, total, frac)

    def test_refuses_changed_config(self, trained, data):
        _, _, agg = data
        with pytest.raises(ConfigError, match="refusing to resume"):
            train.main(dict(TINY, lr=1e-2), agg, trained.parent)

    def test_unknown_key(self, data, tmp_path):
        with pytest.raises(ConfigError, match="lrate"):
            train.main({"lrate": 1.0}, data[2], tmp_path / "x")

    def test_sharded_sampler_partitions(self):
        w = np.array([1.0, 8.0, 1.0])
        whole = list(train.ShardedWeightedSampler(w, 12, seed=3))
        parts = [list(train.ShardedWeightedSampler(w, 12, seed=3, rank=r, world=2)) for r in (0, 1)]
        assert sorted(parts[0] + parts[1]) == sorted(whole) and len(parts[0]) == 6
        assert [d for d, _ in whole] == list(range(12))  # draws are numbered across ranks
        assert np.bincount([t for _, t in whole], minlength=3)[1] > 6  # weight 8 dominates

    def test_repeated_tile_gets_new_crops(self, data):
        # a tile drawn twice in one epoch must not be the same crop twice (the draw seeds it)
        ds = train.TileDataset(data[2], "train", 3, 32, True)
        crops = [ds[(d, 0)][0] for d in range(6)]
        assert len({c.numpy().tobytes() for c in crops}) >= 5
        assert torch.equal(ds[(3, 0)][0], crops[3])  # and each draw is reproducible

    def test_intensity_remap(self, data):
        # off (the defaults): the crops are exactly those of plain augmentation
        plain = train.TileDataset(data[2], "train", 1, 32, True)
        off = train.TileDataset(data[2], "train", 1, 32, True, invert_prob=0.0, gamma_max=1.0)
        for d in range(4):
            assert torch.equal(plain[(d, 0)][0], off[(d, 0)][0])
        # invert_prob 1: every crop is 255 - the plain crop (same crop, labels untouched). The
        # inversion acts on the crop as read, so on these RGB tiles it is exact for an RGB model;
        # a one-channel model then converts to grey, whose float32 weighted sum rounds to the
        # nearest level, so 255 - grey may differ from grey(255 - rgb) by one level where the sum
        # sits on a half (how often depends on the CPU's arithmetic)
        for channels, tol in ((3, 0), (1, 1)):
            plain = train.TileDataset(data[2], "train", channels, 32, True)
            inv = train.TileDataset(data[2], "train", channels, 32, True, invert_prob=1.0)
            for d in range(4):
                x, y = inv[(d, 0)]
                x0, y0 = plain[(d, 0)]
                diff = (x.int() - (255 - x0.int())).abs()
                assert int(diff.max()) <= tol and torch.equal(y, y0)
                assert (diff == 0).float().mean() > 0.99  # off by one level only on ties
        # gamma: a monotonic remap, so the order of intensities is kept and 0 and 255 are fixed
        rng = np.random.default_rng(0)
        ramp = np.arange(256, dtype=np.uint8)[None].repeat(2, 0)
        outs = [train._remap_intensity(ramp, rng, 0.0, 2.0)[0].astype(int) for _ in range(8)]
        for o in outs:
            assert np.all(np.diff(o) >= 0) and o[0] == 0 and o[-1] == 255
        assert any(o[128] > 140 for o in outs) and any(o[128] < 116 for o in outs)
        with pytest.raises(ConfigError, match="invert_prob"):
            train.TileDataset(data[2], "train", 1, 32, True, invert_prob=1.5)

    def test_zoom_crop(self, data):
        # off (the defaults): the crops are exactly those of plain augmentation
        plain = train.TileDataset(data[2], "train", 3, 32, True)
        off = train.TileDataset(data[2], "train", 3, 32, True, zoom_range=[1.0, 1.0])
        for d in range(3):
            assert torch.equal(plain[(d, 0)][0], off[(d, 0)][0])
        # vertical stripes 8 px wide: zoomed in 2x they are 16 px wide, zoomed out 2x 4 px
        lab = (np.arange(256) // 8 % 6).astype(np.uint8)[None].repeat(256, 0)
        img = np.repeat((lab * 40)[..., None], 3, 2)
        rng = np.random.default_rng(0)
        for z, lo, hi in ((2.0, 3, 4), (0.5, 15, 16)):
            for _ in range(4):
                im, lb = train._random_zoom_crop(img, lab, 64, rng, (z, z))
                assert im.shape == (64, 64, 3) and lb.shape == (64, 64)
                assert lo <= np.count_nonzero(np.diff(lb[10].astype(int))) <= hi
                # image and labels stay registered (the grey level still spells the label)
                assert np.mean(np.abs(im[..., 0].astype(int) - lb.astype(int) * 40) < 20) > 0.75
        with pytest.raises(ConfigError, match="zoom_range"):
            train.TileDataset(data[2], "train", 3, 32, True, zoom_range=[2.0, 1.0])

    def test_label_column(self, data, tmp_path):
        # train.label_column picks the manifest column labels are read from (e.g. an aligned
        # folder's "truth"); a missing column is an error that names it
        import pandas as pd

        agg = data[2]
        man = pd.read_csv(agg / "manifest.csv")
        root = tmp_path / "copy"
        root.mkdir()
        for col in ("image", "label"):
            for rel in man[col]:
                (root / rel).parent.mkdir(parents=True, exist_ok=True)
                (root / rel).write_bytes((agg / rel).read_bytes())
        first = cv2.imread(str(agg / man.label[0]), cv2.IMREAD_UNCHANGED)
        write_png(root / "alt/0.png", np.full_like(first, tx.WATER))
        man["truth"] = "alt/0.png"
        man.to_csv(root / "manifest.csv", index=False)
        ds = train.TileDataset(root, "train", 3, 32, False, label_column="truth")
        assert (ds.read(0)[1] == tx.WATER).all()
        assert (train.TileDataset(root, "train", 3, 32, False).read(0)[1] != tx.WATER).any()
        with pytest.raises(ConfigError, match="'pseudo'"):
            train.TileDataset(root, "train", 3, 32, False, label_column="pseudo")

    def test_unreadable_tile_files_are_named(self, data, tmp_path):
        """A corrupt image or a missing label file: an OSError naming that file, from ``read``
        and, for the label, from ``read_label`` (which class weights and soft labels use)."""
        import pandas as pd

        agg = data[2]
        man = pd.read_csv(agg / "manifest.csv")
        root = tmp_path / "copy"
        for col in ("image", "label"):
            for rel in man[col]:
                (root / rel).parent.mkdir(parents=True, exist_ok=True)
                (root / rel).write_bytes((agg / rel).read_bytes())
        man.to_csv(root / "manifest.csv", index=False)
        ds = train.TileDataset(root, "train", 3, 32, False)
        i = int(np.flatnonzero(man.split.to_numpy() == "train")[0])
        row = man.iloc[i]
        lab = ds.read(0)[1]
        np.testing.assert_array_equal(ds.read_label(0), lab)
        (root / row.image).write_bytes(b"not an image")
        with pytest.raises(OSError, match=str(row.image)):
            ds.read(0)
        np.testing.assert_array_equal(ds.read_label(0), lab)  # the label alone still reads
        (root / row.label).unlink()
        with pytest.raises(OSError, match=str(row.label)):
            ds.read_label(0)

    def test_init_from_teacher_checkpoint(self, trained, data, tmp_path):
        # the student starts from the teacher: first conv summed over RGB, every other tensor copied
        teacher = torch.load(trained, weights_only=True)["model"]
        student = models.build_model(dict(TINY["model"], in_channels=1), quiet=True)
        models.init_from_checkpoint(student, trained, 1)
        own = student.state_dict()
        n_summed = 0
        for k, v in teacher.items():
            if v.ndim == 4 and v.shape[1] == 3 and own[k].shape[1] == 1:
                torch.testing.assert_close(own[k], v.sum(1, keepdim=True))
                n_summed += 1
            else:
                torch.testing.assert_close(own[k], v, msg=k)
        assert n_summed == 1
        other = models.build_model({"encoder": "resnet18", "input_size": 64}, quiet=True)
        with pytest.raises(ValueError, match="another architecture"):
            models.init_from_checkpoint(other, trained, 3)
        with pytest.raises(FileNotFoundError, match="init_checkpoint"):
            models.init_from_checkpoint(other, tmp_path / "none.pt", 3)
        # and through train.main: one epoch from the teacher's weights runs
        conf = dict(TINY, epochs=1, samples_per_epoch=4, init_checkpoint=str(trained))
        assert train.main(conf, data[2], tmp_path / "init").exists()

    def test_class_weights_inverse_sqrt(self, data):
        ds = train.TileDataset(data[2], "train", 3, 64, False)
        w = train.class_weights(ds, "inverse_sqrt", 10.0).numpy()
        counts = np.zeros(8)
        for i in range(len(ds)):
            lab = ds.read(i)[1]
            counts += np.bincount(lab.ravel(), minlength=256)[:8]
        f = counts / counts.sum()
        present = f > 0
        ref = 1 / np.sqrt(f[present])
        ref /= (ref * f[present]).sum()
        np.testing.assert_allclose(w[present], ref, rtol=1e-5)
        assert (w[~present] == 1).all()


class TestEvaluateInfer:
    def test_evaluate_writes_confusion(self, trained, data, tmp_path):
        from lightsout.segmentation import evaluate as ev

        out = ev.main({"split": "val"}, trained, data[2], tmp_path / "ev")
        m = json.loads((out / "metrics.json").read_text())
        C = ev.read_confusion(out / "confusion.json")
        cm = np.array(m["confusion"])
        np.testing.assert_allclose(
            C[cm.sum(1) > 0], (cm / np.maximum(cm.sum(1, keepdims=True), 1))[cm.sum(1) > 0]
        )
        np.testing.assert_allclose(np.load(out / "confusion.npy"), C)
        assert m["per_class"]["animal"]["support"] == 0 and C[0, 0] == 1.0  # no truth: identity row
        # the counts equal an independent recount over the val tiles
        model, _ = models.load_checkpoint(trained)
        ref = np.zeros((8, 8), int)
        man = aggregate.read_manifest(data[2])
        for row in man[man.split == "val"].itertuples():
            img = cv2.cvtColor(cv2.imread(str(data[2] / row.image)), cv2.COLOR_BGR2RGB)
            lab = cv2.imread(str(data[2] / row.label), cv2.IMREAD_UNCHANGED)
            # in the precision inference runs in here (bf16 only where it is fast)
            with torch.no_grad(), models.autocast(torch.device("cpu")):
                pred = model(
                    models.normalize(torch.from_numpy(img.transpose(2, 0, 1).copy())[None])
                ).argmax(1)[0]
            keep = lab != 255
            np.add.at(ref, (lab[keep], pred.numpy()[keep]), 1)
        np.testing.assert_array_equal(cm, ref)

    def test_infer_folder(self, trained, data, tmp_path):
        _, fl, _ = data
        src = fl / "images/rgb"
        (tmp_path / "in").mkdir()
        for p in sorted(src.iterdir())[:2]:
            (tmp_path / "in" / p.name).write_bytes(p.read_bytes())
        (tmp_path / "in/broken.png").write_bytes(b"nope")
        out = infer.main({}, trained, tmp_path / "in", tmp_path / "seg")
        s = json.loads((out / "summary.json").read_text())
        assert s["frames"] == 2 and s["failed"] == 1 and "broken.png" in s["failures"][0]["image"]
        lab = cv2.imread(str(out / "labels/000000.png"), cv2.IMREAD_UNCHANGED)
        conf = cv2.imread(str(out / "confidence/000000.png"), cv2.IMREAD_UNCHANGED)
        assert lab.shape == conf.shape == (96, 128) and lab.dtype == np.uint8
        assert (
            lab.max() < tx.NUM_CLASSES and conf.min() >= 255 // tx.NUM_CLASSES
        )  # softmax max >= 1/K

    def test_evaluate_refuses_missing_reference_column(self, trained, data, tmp_path):
        with pytest.raises(ValueError, match="truth"):
            evaluate.main({"reference": "truth"}, trained, data[2], tmp_path / "ev2")


@pytest.mark.slow
def test_ddp_two_ranks_on_cpu(data, tmp_path):
    """torchrun with 2 CPU ranks (gloo): rank 0 writes the checkpoint, the run completes."""
    import os
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "lightsout", "train", str(data[2]), "--out", str(tmp_path / "ddp"), "--preset", "cpu",
           "--epochs", "1", "--set", "model.input_size=64", "--set", "batch_size=2",
           "--set", "samples_per_epoch=8", "--set", "device=cpu"]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    hist = json.loads((tmp_path / "ddp/history.json").read_text())
    assert len(hist) == 1 and np.isfinite(hist[0]["loss"])
    models.load_checkpoint(tmp_path / "ddp/best.pt")


def _kd_folder(agg, root):
    """The aggregated tiles as an aligned folder: each tile's own RGB image is its ``rgb`` crop."""
    import shutil

    import pandas as pd

    out = root / "kd_agg"
    if not out.exists():
        shutil.copytree(agg, out)
        man = pd.read_csv(out / "manifest.csv")
        man["rgb"] = man["image"]
        man.to_csv(out / "manifest.csv", index=False)
    return out


class TestDistill:
    def test_loss_matches_a_per_pixel_reference(self):
        # KL(teacher || student) at temperature T, weighted by the hard label's class weight and
        # averaged over the labelled pixels, written out pixel by pixel in numpy
        rng = np.random.default_rng(0)
        K, T = tx.NUM_CLASSES, 2.0
        logits = torch.tensor(rng.normal(0, 2, (2, K, 3, 4)), dtype=torch.float32)
        p = rng.dirichlet(np.ones(K) * 0.5, (2, 3, 4)).transpose(0, 3, 1, 2)
        soft = torch.tensor(np.round(p * 255), dtype=torch.uint8)
        labels = torch.tensor(rng.integers(0, K, (2, 3, 4)))
        labels[0, 0, :2] = tx.IGNORE
        w = torch.tensor(rng.uniform(0.5, 3.0, K), dtype=torch.float32)
        got = float(train.distillation_loss(logits, soft, labels, w, T))
        num = den = 0.0
        for b in range(2):
            for i in range(3):
                for j in range(4):
                    y = int(labels[b, i, j])
                    if y == tx.IGNORE:
                        continue
                    q = np.maximum(soft[b, :, i, j].numpy() / 255.0, 0.5 / 255.0) ** (1 / T)
                    q /= q.sum()
                    z = logits[b, :, i, j].double().numpy() / T
                    log_s = z - z.max() - np.log(np.exp(z - z.max()).sum())
                    num += float(w[y]) * float((q * (np.log(q) - log_s)).sum())
                    den += float(w[y])
        assert got == pytest.approx(num / den, rel=1e-5)
        # zero where the student already is the teacher; NaN with no labelled pixel, as CE
        same = torch.log(soft.float().clamp_min(0.5) / 255.0)
        assert float(train.distillation_loss(same, soft, labels, w, T)) == pytest.approx(
            0, abs=1e-6
        )
        none = torch.full_like(labels, tx.IGNORE)
        assert np.isnan(float(train.distillation_loss(logits, soft, none, w, T)))
        with pytest.raises(ConfigError, match="temperature"):
            train.distillation_loss(logits, soft, labels, w, 0.0)

    def test_soft_labels_follow_the_crop_and_leave_it_unchanged(self, data):
        # one-hot soft labels of the tile's own labels: after any crop, rotation and flip their
        # argmax is still the label, and image and label crops are those without soft labels
        ds = train.TileDataset(data[2], "train", 1, 32, True)
        plain = train.TileDataset(data[2], "train", 1, 32, True)
        onehot = []
        for i in range(len(ds)):
            lab = ds.read(i)[1]
            onehot.append(np.eye(tx.NUM_CLASSES, dtype=np.uint8)[np.minimum(lab, 7)] * 255)
        ds.set_soft_labels(onehot)
        for d in range(6):
            x, y, s = ds[(d, d % len(ds))]
            x0, y0 = plain[(d, d % len(ds))]
            assert torch.equal(x, x0) and torch.equal(y, y0)
            assert s.shape == (tx.NUM_CLASSES, 32, 32) and s.dtype == torch.uint8
            keep = y != tx.IGNORE
            assert keep.any() and torch.equal(s.argmax(0)[keep], y[keep])
        with pytest.raises(ValueError, match="soft-label maps"):
            ds.set_soft_labels(onehot[:1])
        zoomed = train.TileDataset(data[2], "train", 1, 32, True, zoom_range=[1.0, 2.0])
        with pytest.raises(ConfigError, match="zoom_range"):
            zoomed.set_soft_labels(onehot)

    def test_teacher_soft_labels_are_the_teachers_prediction(self, trained, data, tmp_path):
        from lightsout.segmentation.align import predict

        folder = _kd_folder(data[2], data[0])
        ds = train.TileDataset(folder, "train", 1, 32, True)
        soft = train.teacher_soft_labels(ds, trained, torch.device("cpu"))
        model, _ = models.load_checkpoint(trained)
        for i in range(len(ds)):
            rgb = cv2.cvtColor(cv2.imread(str(folder / ds.table.rgb[i])), cv2.COLOR_BGR2RGB)
            cls, conf = predict(model, rgb, 3, torch.device("cpu"))
            assert soft[i].shape == (*cls.shape, tx.NUM_CLASSES)
            agree = soft[i].argmax(2) == cls  # quantisation may swap a near tie
            assert agree.mean() > 0.99
            np.testing.assert_allclose(soft[i].max(2) / 255.0, conf, atol=0.5 / 255 + 1e-6)
        # the aggregated folder has no rgb column; a one-channel model is no RGB teacher
        with pytest.raises(ConfigError, match="'rgb' column"):
            train.teacher_soft_labels(
                train.TileDataset(data[2], "train", 1, 32, True), trained, torch.device("cpu")
            )
        grey = train.main(
            dict(TINY, epochs=1, samples_per_epoch=4, model=dict(TINY["model"], in_channels=1)),
            folder,
            tmp_path / "grey",
        )
        with pytest.raises(ConfigError, match="3-channel"):
            train.teacher_soft_labels(ds, grey, torch.device("cpu"))

    def test_student_trains_with_soft_labels(self, trained, data, tmp_path):
        folder = _kd_folder(data[2], data[0])
        conf = dict(
            TINY,
            epochs=2,
            model=dict(TINY["model"], in_channels=1),
            distill={"teacher": str(trained), "weight": 1.0, "temperature": 2.0},
        )
        best = train.main(conf, folder, tmp_path / "kd")
        hist = json.loads((best.parent / "history.json").read_text())
        assert all(np.isfinite(h["kd_loss"]) and h["kd_loss"] >= 0 for h in hist)
        assert hist[-1]["kd_loss"] < hist[0]["kd_loss"]  # it learns the teacher's distribution
        with pytest.raises(ConfigError, match="zoom_range"):
            train.main(dict(conf, zoom_range=[1.0, 2.0]), folder, tmp_path / "kd_zoom")


def _cpu_flags() -> set[str] | None:
    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return None
    line = next((x for x in text.splitlines() if x.startswith("flags")), None)
    return set(line.split(":", 1)[1].split()) if line else None


class TestPrecision:
    """``precision: auto``: mixed precision only where it is fast (``models.autocast``)."""

    def test_choice_per_device_and_value(self, monkeypatch):
        cpu, cuda = torch.device("cpu"), torch.device("cuda")
        for fast, want in ((True, torch.bfloat16), (False, None)):
            monkeypatch.setattr(models, "cpu_has_fast_bf16", lambda fast=fast: fast)
            assert models.autocast_dtype(cpu, "auto") is want
            assert models.autocast_dtype(cpu, "bf16") is torch.bfloat16  # forced
            assert models.autocast_dtype(cpu, "fp32") is None
            assert models.autocast_dtype(cuda, "auto") is torch.float16
        assert models.precision_name(cpu, "auto") == "fp32"  # the last patch: no fast bf16
        assert models.precision_name(cuda, "auto") == "fp16-amp"
        assert models.precision_name(cpu, "bf16") == "bf16-autocast"
        with pytest.raises(ValueError, match="fp16"):
            models.autocast_dtype(cpu, "fp16")

    def test_fast_bf16_follows_the_cpu_flags(self):
        # the kernel's CPU flags are the independent reference: no AVX-512 and no AMX, no fast
        # bf16 (oneDNN would emulate it); native bf16 instructions, fast bf16
        flags = _cpu_flags()
        if flags is None:
            pytest.skip("no /proc/cpuinfo flags on this system")
        if {"avx512_bf16", "amx_bf16"} & flags:
            assert models.cpu_has_fast_bf16()
        elif not any(f.startswith(("avx512", "amx")) for f in flags):
            assert not models.cpu_has_fast_bf16()
        else:
            pytest.skip("AVX-512 without native bf16: oneDNN's own call, no reference here")

    def test_auto_without_fast_bf16_trains_exactly_as_fp32(self, data, tmp_path, monkeypatch):
        agg = data[2]
        conf = dict(TINY, epochs=1, samples_per_epoch=16, num_threads=1)
        fp32 = train.main(conf, agg, tmp_path / "fp32")
        monkeypatch.setattr(models, "cpu_has_fast_bf16", lambda: False)
        auto = train.main(dict(conf, precision="auto"), agg, tmp_path / "auto")
        bf16 = train.main(dict(conf, precision="bf16"), agg, tmp_path / "bf16")
        states = [torch.load(p, weights_only=True)["model"] for p in (fp32, auto, bf16)]
        same = [all(torch.equal(s[k], states[0][k]) for k in states[0]) for s in states[1:]]
        assert same == [True, False]  # auto is fp32 here; bf16 autocast is not
        ran = [json.loads((p.parent / "history.json").read_text())[0]["precision"]
               for p in (fp32, auto, bf16)]  # fmt: skip
        assert ran == ["fp32", "fp32", "bf16-autocast"]
        with pytest.raises(ConfigError, match="train.precision"):
            train.main(dict(conf, precision="fp16"), agg, tmp_path / "bad")

    def test_inference_auto_without_fast_bf16_is_fp32(self, trained, monkeypatch):
        from lightsout.segmentation.align import predict_probs

        model, _ = models.load_checkpoint(trained)
        img = np.random.default_rng(0).integers(0, 256, (40, 56, 3), dtype=np.uint8)
        cpu = torch.device("cpu")
        ref = predict_probs(model, img, 3, cpu, precision="fp32")
        monkeypatch.setattr(models, "cpu_has_fast_bf16", lambda: False)
        assert torch.equal(predict_probs(model, img, 3, cpu), ref)
        assert not torch.equal(predict_probs(model, img, 3, cpu, precision="bf16"), ref)
