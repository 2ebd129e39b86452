"""The less backbone (PolarNet, less-core/src/nn/model.rs) and its training step, in PyTorch on the CPU, for
`cargo xtask bench train`: the same layers, widths, grid, point count, loss terms and Adam step, so the Rust
step time can be put beside PyTorch's. Inputs are random points with the same count and grid (the cost does
not depend on where the points fall, and a range-image grid runs the same network as a polar one: only the
cell a point falls in differs). Prints one JSON line.

Usage: python3 polarnet_torch.py --points 80000 --samples 2 --steps 5 --threads 2 \
           [--range-bins 64 --azimuth-bins 256 --width 16 --depth 3] [--terms ce,proto] [--no-circular]
"""
import argparse
import json
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class ConvBlock(nn.Module):
    def __init__(self, i, o, circular):
        super().__init__()
        self.circular = circular
        self.conv = nn.Conv2d(i, o, 3, padding=(1, 0) if circular else 1, bias=False)
        self.norm = nn.BatchNorm2d(o, eps=1e-5, momentum=0.1)

    def forward(self, x):
        if self.circular:
            x = F.pad(x, (1, 1, 0, 0), mode="circular")
        return F.relu(self.norm(self.conv(x)))


class PolarNet(nn.Module):
    def __init__(self, range_bins=64, azimuth_bins=256, width=16, depth=3, embedding=32, projection=32, classes=19, circular=True):
        super().__init__()
        self.rb, self.ab, self.w = range_bins, azimuth_bins, width
        self.point_in = nn.Linear(6, width)
        self.point_norm = nn.BatchNorm1d(width)
        self.point_out = nn.Linear(width, width)
        self.down = nn.ModuleList()
        c = width
        for d in range(depth):
            o = width << d
            self.down.append(nn.Sequential(ConvBlock(c, o, circular), ConvBlock(o, o, circular)))
            c = o
        self.up = nn.ModuleList()
        for d in reversed(range(depth - 1)):
            o = width << d
            self.up.append(nn.Sequential(ConvBlock(c + o, o, circular), ConvBlock(o, o, circular)))
            c = o
        self.fuse = nn.Linear(width + c, embedding)
        self.fuse_norm = nn.BatchNorm1d(embedding)
        self.classifier = nn.Linear(embedding, classes)
        self.head = nn.Sequential(nn.Linear(embedding, embedding), nn.ReLU(), nn.Linear(embedding, projection))

    def forward(self, feats, cell, count, samples):
        pf = F.relu(self.point_out(F.relu(self.point_norm(self.point_in(feats)))))
        cells = samples * self.rb * self.ab
        grid = torch.zeros(cells, self.w).index_add_(0, cell, pf) / count
        x = grid.view(samples, self.rb, self.ab, self.w).permute(0, 3, 1, 2)
        skips = []
        for d, block in enumerate(self.down):
            if d > 0:
                x = F.avg_pool2d(x, 2)
            x = block(x)
            skips.append(x)
        skips.pop()
        for block in self.up:
            x = torch.cat([F.interpolate(x, scale_factor=2, mode="nearest"), skips.pop()], 1)
            x = block(x)
        back = x.permute(0, 2, 3, 1).reshape(cells, -1).index_select(0, cell)
        f = F.relu(self.fuse_norm(self.fuse(torch.cat([pf, back], 1))))
        return F.log_softmax(self.classifier(f), -1), self.head(f)


def lovasz_softmax(probs, y):
    """Lovász-softmax (Berman et al., CVPR 2018) over the classes present in `y`: per class, the errors
    |[y = c] - p_c| sorted descending, dotted with the Jaccard loss's increments along that order."""
    losses = []
    for c in torch.unique(y):
        fg = (y == c).float()
        err, perm = torch.sort((fg - probs[:, c]).abs(), descending=True)
        fg = fg[perm]
        gts = fg.sum()
        jaccard = 1.0 - (gts - fg.cumsum(0)) / (gts + (1.0 - fg).cumsum(0))
        jaccard = torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]])
        losses.append(torch.dot(err, jaccard))
    return torch.stack(losses).mean()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=80000)
    ap.add_argument("--samples", type=int, default=2)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--range-bins", type=int, default=64)
    ap.add_argument("--azimuth-bins", type=int, default=256)
    ap.add_argument("--width", type=int, default=16)
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--embedding", type=int, default=32)
    ap.add_argument("--projection", type=int, default=32)
    ap.add_argument("--no-circular", action="store_true")
    # The loss terms of the step: weighted cross-entropy, Lovász-softmax, the prototype term.
    ap.add_argument("--terms", default="ce,proto")
    a = ap.parse_args()
    terms = set(a.terms.split(","))
    unknown = terms - {"ce", "lovasz", "proto"}
    if unknown or not terms:
        ap.error(f"--terms: unknown or no terms {sorted(unknown)} (known: ce, lovasz, proto)")
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = PolarNet(a.range_bins, a.azimuth_bins, a.width, a.depth, a.embedding, a.projection, circular=not a.no_circular)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    n, cells = a.points, a.samples * a.range_bins * a.azimuth_bins
    feats = torch.randn(n, 6)
    cell = torch.randint(0, cells, (n,))
    count = torch.bincount(cell, minlength=cells).clamp(min=1).float().unsqueeze(1)
    y = torch.randint(0, 19, (n,))
    w = torch.ones(19)
    protos = torch.randn(19, a.projection)

    def step():
        lp, z = net(feats, cell, count, a.samples)
        loss = lp.sum() * 0.0
        if "ce" in terms:
            loss = loss + F.nll_loss(lp, y, weight=w)
        if "lovasz" in terms:
            loss = loss + lovasz_softmax(lp.exp(), y)
        if "proto" in terms:
            sim = F.normalize(z, dim=1) @ F.normalize(protos, dim=1).t() / 0.1
            loss = loss + F.nll_loss(F.log_softmax(sim, -1), y, weight=w)
        opt.zero_grad()
        loss.backward()
        opt.step()
        return loss

    def forward():
        # Inference: running statistics, no graph.
        net.eval()
        with torch.no_grad():
            net(feats, cell, count, a.samples)
        net.train()

    step()
    t_step = []
    for _ in range(a.steps):
        t = time.perf_counter()
        step()
        t_step.append(time.perf_counter() - t)
    forward()
    t_fwd = []
    for _ in range(a.steps):
        t = time.perf_counter()
        forward()
        t_fwd.append(time.perf_counter() - t)
    med = lambda v: sorted(v)[len(v) // 2]
    print(json.dumps({"torch": torch.__version__, "threads": torch.get_num_threads(), "points": n, "terms": sorted(terms), "step_s": med(t_step), "forward_s": med(t_fwd)}))


if __name__ == "__main__":
    main()
