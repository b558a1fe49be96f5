"""Training of the row's learned C-M-S detector: a small CenterNet-style network, exported to ONNX.

Paper 002's detector is a keypoint heatmap network at stride 4. This one predicts, at stride 4 of the
rectified left image shrunk to the working width: a heatmap per keypoint (C, M, S), and at each collar C its
sub-cell offset and the vectors to its own M and S, so a leaf's three keypoints come out grouped (CenterNet's
object-as-centre idea, with the collar as the centre). It trains on the CPU in under an hour on examples from
simulated logs of tuning seeds (``heatmap_data``), with appearance randomised per sample (white balance,
brightness, gamma, hue and saturation, blur, noise, scale, mirror) so that it does not learn one renderer's
colours. The same command with the same examples and seed gives the same weights on the same machine.

    python -m analysis.row.heatmap_train examples.npz --out analysis/row/models/cms_heatmap.onnx [--steps N]

Needs PyTorch and onnx (``pip install torch onnx``; not needed to run the detector, which uses onnxruntime).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from .heatmap import STRIDE, VEC_SCALE

SIGMA_CELLS = 1.0  # the keypoint heatmaps' Gaussian, in stride-4 cells
CROP = 256


def _model():
    import torch
    from torch import nn

    def conv(cin, cout, stride=1):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    def block(cin, cout, stride=1):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                             nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    class CmsNet(nn.Module):
        """An encoder to stride 32 and a decoder back to stride 4 with skips; heads: 3 heatmaps, 6 regressions."""

        def __init__(self):
            super().__init__()
            w = [16, 32, 48, 64, 96]
            self.e1, self.e2, self.e3 = conv(3, w[0], 2), block(w[0], w[1], 2), block(w[1], w[2], 2)
            self.e4, self.e5 = block(w[2], w[3], 2), block(w[3], w[4], 2)
            self.d4, self.d3, self.d2 = block(w[4] + w[3], w[3]), block(w[3] + w[2], w[2]), conv(w[2] + w[1], w[1])
            self.heat = nn.Sequential(nn.Conv2d(w[1], 32, 3, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(32, 3, 1))
            self.reg = nn.Sequential(nn.Conv2d(w[1], 32, 3, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(32, 6, 1))
            self.heat[-1].bias.data.fill_(-2.19)  # CenterNet's prior: the heatmaps start near 0.1

        def forward(self, x):
            up = nn.functional.interpolate
            s2 = self.e1(x)
            s4 = self.e2(s2)
            s8 = self.e3(s4)
            s16 = self.e4(s8)
            s32 = self.e5(s16)
            y = self.d4(torch.cat([up(s32, size=s16.shape[2:], mode="nearest"), s16], 1))
            y = self.d3(torch.cat([up(y, size=s8.shape[2:], mode="nearest"), s8], 1))
            y = self.d2(torch.cat([up(y, size=s4.shape[2:], mode="nearest"), s4], 1))
            return torch.sigmoid(self.heat(y)), self.reg(y)

    return CmsNet()


# ---------------------------------------------------------------- examples and targets

def augment(img: np.ndarray, trips: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random crop of CROP x CROP at a random scale, mirrored at random, in randomised appearance."""
    s = float(np.exp(rng.uniform(np.log(0.8), np.log(1.25))))
    h, w = img.shape[:2]
    big = cv2.resize(img, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    t = trips.copy()
    t[:, :6] *= s
    bh, bw = big.shape[:2]
    vis = t[t[:, 6] > 0]
    if len(vis) and rng.random() < 0.8:  # most crops hold a leaf
        c = vis[rng.integers(len(vis)), :2]
        x0 = int(np.clip(c[0] - rng.uniform(16, CROP - 16), 0, bw - CROP))
        y0 = int(np.clip(c[1] - rng.uniform(16, CROP - 16), 0, bh - CROP))
    else:
        x0, y0 = int(rng.integers(0, bw - CROP + 1)), int(rng.integers(0, bh - CROP + 1))
    crop = big[y0:y0 + CROP, x0:x0 + CROP].astype(np.float32)
    t[:, 0:6:2] -= x0
    t[:, 1:6:2] -= y0
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
        t[:, 0:6:2] = CROP - 1 - t[:, 0:6:2]
    crop = _appearance(crop, rng)
    return crop, t


def _appearance(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    hsv = cv2.cvtColor(np.clip(x, 0, 255).astype(np.uint8), cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-12, 12)) % 180  # OpenCV's hue is 0-180
    hsv[..., 1] *= rng.uniform(0.6, 1.3)
    x = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
    x *= rng.uniform(0.8, 1.25, 3) * rng.uniform(0.55, 1.5)  # white balance, exposure
    x = 255.0 * (np.clip(x, 0, 255) / 255.0) ** rng.uniform(0.7, 1.45)
    if rng.random() < 0.6:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.4))
    x += rng.normal(0, rng.uniform(0, 8), x.shape)
    return np.clip(x, 0, 255)


def targets(trips: np.ndarray, size: int, hidden_collars: str = "negative") -> tuple[np.ndarray, ...]:
    """(heatmaps 3xHxW, heatmap weights 3xHxW, regression 6xHxW and its mask) at stride 4 for a crop of size x
    size. A hidden leaf's M and S are not taught either way; its collar is taught as no leaf ("negative": the 3D
    stage would measure its midrib on the leaf in front of it) or not at all ("ignore")."""
    n = size // STRIDE
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    heat = np.zeros((3, n, n), np.float32)
    weight = np.ones((3, n, n), np.float32)
    reg = np.zeros((6, n, n), np.float32)
    mask = np.zeros((n, n), np.float32)
    for t in trips:
        cells = t[:6].reshape(3, 2) / STRIDE
        for k in range(3):
            g = np.exp(-((xx - cells[k, 0]) ** 2 + (yy - cells[k, 1]) ** 2) / (2 * SIGMA_CELLS ** 2))
            if t[6] > 0:
                heat[k] = np.maximum(heat[k], g)
            elif k > 0 or hidden_collars == "ignore":
                weight[k][g > 0.05] = 0.0
        if t[6] > 0:
            i, j = int(cells[0, 1]), int(cells[0, 0])
            if 0 <= i < n and 0 <= j < n:
                reg[:, i, j] = [cells[0, 0] - j, cells[0, 1] - i, *((t[2:4] - t[0:2]) / VEC_SCALE),
                                *((t[4:6] - t[0:2]) / VEC_SCALE)]
                mask[i, j] = 1.0
    for k in range(3):  # a visible keypoint's own neighbourhood is always taught
        weight[k][heat[k] > 0.05] = 1.0
        for t in trips:
            if t[6] > 0:
                c = t[2 * k:2 * k + 2] / STRIDE
                i, j = int(c[1]), int(c[0])
                if 0 <= i < n and 0 <= j < n:
                    heat[k, i, j] = 1.0  # the peak's own cell is the positive
    return heat, weight, reg, mask


def focal_loss(pred, gt, weight):
    """CenterNet's penalty-reduced focal loss over the heatmaps, per positive."""
    import torch

    pred = pred.clamp(1e-4, 1 - 1e-4)
    pos = (gt >= 1.0).float()
    pos_loss = torch.log(pred) * (1 - pred) ** 2 * pos
    neg_loss = torch.log(1 - pred) * pred ** 2 * (1 - gt) ** 4 * (1 - pos) * weight
    return -(pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def batch(images, trips_of, idx, rng, hidden_collars: str = "negative"):
    xs, hs, ws, rs, ms = [], [], [], [], []
    for i in idx:
        x, t = augment(images[i], trips_of[i], rng)
        h, w, r, m = targets(t, CROP, hidden_collars)
        xs.append(x.transpose(2, 0, 1) / 255.0)
        hs.append(h), ws.append(w), rs.append(r), ms.append(m)
    return [np.ascontiguousarray(np.stack(a), dtype=np.float32) for a in (xs, hs, ws, rs, ms)]


def train(examples: Path, out: Path, steps: int, batch_size: int, seed: int, hold_out: int | None,
          checkpoint: int = 0, hidden_collars: str = "negative") -> None:
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    d = np.load(examples)
    images, trips, offsets, source = d["images"], d["triplets"], d["offsets"], d["source"]
    trips_of = [trips[offsets[i]:offsets[i + 1]] for i in range(len(images))]
    train_idx = np.array([i for i in range(len(images)) if source[i] != hold_out])
    rng = np.random.default_rng(seed)
    net = _model().to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3, weight_decay=1e-4)
    warm = max(1, steps // 20)  # a short warm-up, then a cosine decay to zero
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: min(1.0, (k + 1) / warm) * 0.5 * (1 + np.cos(np.pi * min(k, steps) / steps)))
    t0 = time.monotonic()
    for step in range(steps):
        x, h, w, r, m = (torch.from_numpy(a) for a in batch(images, trips_of, rng.choice(train_idx, batch_size), rng,
                                                                  hidden_collars))
        x = x.to(memory_format=torch.channels_last)
        net.train()
        heat, reg = net(x)
        lh = focal_loss(heat, h, w)
        lr_ = (torch.abs(reg - r) * m[:, None]).sum() / m.sum().clamp(min=1.0)
        loss = lh + lr_
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % 50 == 0 or step == steps - 1:
            print(f"step {step}/{steps} heat {lh.item():.3f} reg {lr_.item():.3f} {time.monotonic() - t0:.0f} s", flush=True)
        if checkpoint and step and step % checkpoint == 0:  # a look at the network before the run ends
            export(net, out.with_name(f"{out.stem}.step{step}{out.suffix}"))
    export(net, out)


def export(net, out: Path) -> None:
    """The network as ONNX with a free image size: input (1, 3, H, W) RGB in [0, 1], H and W multiples of 32."""
    import torch

    net.eval()
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(net, torch.zeros(1, 3, 512, 640), str(out), input_names=["image"], output_names=["heat", "reg"],
                      dynamic_axes={"image": {2: "h", 3: "w"}, "heat": {2: "h4", 3: "w4"}, "reg": {2: "h4", 3: "w4"}},
                      opset_version=17, dynamo=False)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.row.heatmap_train", description=__doc__.split("\n\n")[0])
    ap.add_argument("examples", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hold-out", type=int, default=None, help="index of a log whose pairs are left out of training")
    ap.add_argument("--hidden-collars", choices=("negative", "ignore"), default="negative",
                    help="a mostly hidden leaf's collar is taught as no leaf (default) or not taught")
    ap.add_argument("--checkpoint", type=int, default=0, help="also export the network every N steps")
    ap.add_argument("--force", action="store_true", help="replace an existing --out")
    a = ap.parse_args(argv)
    if a.out.exists() and not a.force:
        print(f"heatmap_train: {a.out} exists; not overwritten (--force replaces it)", file=sys.stderr)
        return 2
    if not a.examples.is_file():
        print(f"heatmap_train: no such examples file: {a.examples}", file=sys.stderr)
        return 2
    train(a.examples, a.out, a.steps, a.batch, a.seed, a.hold_out, a.checkpoint, a.hidden_collars)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
