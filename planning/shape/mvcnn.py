"""A small multi-view CNN (after Su et al. 2015) trained from scratch on the depth renders.

Each view goes through the same convolutional trunk and a fully connected
hidden layer (the paper's fc7); the hidden activations are max-pooled over
the views and a linear layer predicts the category. The max-pooled hidden
layer is the descriptor that PCA reduces to psi. AlexNet on 227-pixel
images (the paper) is far beyond two CPU cores; 32-pixel depth images and
three narrow conv blocks separate the corpus categories (97 % 1-NN on held-out
objects in a trial on 800 objects) and train in well under a minute.

Training is seeded and deterministic on a given machine and thread count:
one torch generator orders the batches, picks the view subsets and flips,
and deterministic algorithms are switched on while it runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class NetConfig:
    """channels: output channels of the conv blocks (each halves the image); hidden: fc7 width."""

    channels: tuple[int, ...] = (8, 16, 32)
    hidden: int = 128


@dataclass(frozen=True)
class TrainConfig:
    """epochs: passes over a class-balanced sample of the training objects (each class gives at
    most the median class size per epoch, so 1,000 uncategorised objects do not swamp 25 mugs);
    batch_objects per step; views_per_step: a random subset of each object's views is pooled per
    step (augmentation, and cheaper steps); learning_rate for Adam (cosine decay); threads for torch."""

    epochs: int = 30
    batch_objects: int = 32
    views_per_step: int = 12
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    dropout: float = 0.3
    seed: int = 0
    threads: int = 2

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_objects < 1 or self.views_per_step < 1:
            raise ValueError("epochs, batch_objects and views_per_step must be at least 1")


class MVCNN(nn.Module):
    """Input (B, V, S, S) depth images in [0, 1]; S divisible by 2 ** len(channels)."""

    def __init__(self, n_classes: int, image_size: int, config: NetConfig = NetConfig(), dropout: float = 0.3):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 1
        for c in config.channels:
            layers += [nn.Conv2d(c_in, c, 3, padding=1), nn.BatchNorm2d(c), nn.ReLU(), nn.MaxPool2d(2)]
            c_in = c
        side = image_size // 2 ** len(config.channels)
        if side < 1:
            raise ValueError(f"image size {image_size} is too small for {len(config.channels)} conv blocks")
        self.trunk = nn.Sequential(*layers, nn.Flatten(), nn.Linear(c_in * side * side, config.hidden), nn.ReLU())
        self.head = nn.Sequential(nn.Dropout(dropout), nn.Linear(config.hidden, n_classes))

    def pooled(self, views: torch.Tensor) -> torch.Tensor:
        """Max over views of the hidden layer: (B, V, S, S) -> (B, hidden)."""
        b, v, s, _ = views.shape
        hidden = self.trunk(views.reshape(b * v, 1, s, s)).reshape(b, v, -1)
        return hidden.max(dim=1).values

    def forward(self, views: torch.Tensor) -> torch.Tensor:
        """Class logits (B, n_classes)."""
        return self.head(self.pooled(views))


@dataclass
class TrainResult:
    """The trained network (eval mode), per-epoch mean training loss, and seconds taken."""

    net: MVCNN
    losses: list[float]
    seconds: float


class _TorchSettings:
    """Deterministic algorithms and a thread count for the duration of a block, restored after."""

    def __init__(self, threads: int):
        self.threads = threads

    def __enter__(self):
        self.saved = (torch.get_num_threads(), torch.are_deterministic_algorithms_enabled())
        torch.set_num_threads(self.threads)
        torch.use_deterministic_algorithms(True)

    def __exit__(self, *exc):
        torch.set_num_threads(self.saved[0])
        torch.use_deterministic_algorithms(self.saved[1])


def train_mvcnn(views: np.ndarray, labels: np.ndarray, n_classes: int, config: TrainConfig = TrainConfig(),
                net_config: NetConfig = NetConfig(), progress=None) -> TrainResult:
    """Train on views (N, V, S, S) uint8 or float in [0, 1] with integer labels (N,) in [0, n_classes).

    progress: optional callable(epoch, loss) called after each epoch.
    """
    start = time.perf_counter()
    x = torch.as_tensor(_as_float(views))
    y = torch.as_tensor(np.asarray(labels, dtype=np.int64))
    n, v = x.shape[:2]
    members = [torch.nonzero(y == c).flatten() for c in range(n_classes)]
    members = [m for m in members if len(m)]
    cap = int(np.median([len(m) for m in members]))
    per_epoch = sum(min(len(m), cap) for m in members)
    with _TorchSettings(config.threads):
        gen = torch.Generator().manual_seed(config.seed)
        torch.manual_seed(config.seed)
        net = MVCNN(n_classes, x.shape[-1], net_config, config.dropout)
        opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
        steps = config.epochs * int(np.ceil(per_epoch / config.batch_objects))
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
        loss_fn = nn.CrossEntropyLoss()
        k = min(config.views_per_step, v)
        losses = []
        net.train()
        for epoch in range(config.epochs):
            chosen = torch.cat([m[torch.randperm(len(m), generator=gen)[:cap]] for m in members])
            order = chosen[torch.randperm(len(chosen), generator=gen)]
            total = 0.0
            for i in range(0, len(order), config.batch_objects):
                idx = order[i:i + config.batch_objects]
                pick = torch.argsort(torch.rand(len(idx), v, generator=gen), dim=1)[:, :k]
                batch = x[idx[:, None], pick]
                # Mirror images: the principal frame leaves the handedness of a view ambiguous.
                flip = torch.rand(len(idx), generator=gen) < 0.5
                batch[flip] = batch[flip].flip(-1)
                loss = loss_fn(net(batch), y[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                total += float(loss.detach()) * len(idx)
            losses.append(total / len(order))
            if progress is not None:
                progress(epoch, losses[-1])
        net.eval()
    return TrainResult(net, losses, time.perf_counter() - start)


def pooled_features(net: MVCNN, views: np.ndarray, batch: int = 64, threads: int = 1) -> np.ndarray:
    """Max-pooled hidden activations (N, hidden) float64 of views (N, V, S, S), in eval mode."""
    x = _as_float(views)
    out = []
    with _TorchSettings(threads), torch.no_grad():
        net.eval()
        for i in range(0, len(x), batch):
            out.append(net.pooled(torch.as_tensor(x[i:i + batch])).double().numpy())
    return np.concatenate(out) if out else np.zeros((0, net.trunk[-2].out_features))


def predict(net: MVCNN, views: np.ndarray, threads: int = 1) -> np.ndarray:
    """Predicted class indices (N,) for views (N, V, S, S)."""
    with _TorchSettings(threads), torch.no_grad():
        net.eval()
        return net(torch.as_tensor(_as_float(views))).argmax(dim=1).numpy()


def _as_float(views: np.ndarray) -> np.ndarray:
    views = np.asarray(views)
    if views.dtype == np.uint8:
        return views.astype(np.float32) / 255.0
    return views.astype(np.float32)
