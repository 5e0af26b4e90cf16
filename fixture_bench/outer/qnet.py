"""The outer loop's Q-network: Q_w(depth image, fixture pose) -> predicted R^f in [0, 1] (paper, Section IV-A).

Context: the top-down depth image ``fixture_context()`` renders (``fixture_bench.tasks.base``): float32
metres, ``(60, 80)`` per scene (a batch ``(n, 60, 80)``), the camera 0.6 m above the table looking straight
down, so the table reads ~0.6 and whatever stands on it less. The network sees the height above the image's
median depth (the table, which fills most of the view) in units of ``depth_scale_m``: it does not depend on
the camera's height, and an object 5 cm tall reads 1.

Network: three convolutions, then a spatial soft-argmax (the expected image position of each feature
channel, so *where* the hole or bolt is becomes an input number, as it must for the best pose to follow it)
and the channels' mean activation; an MLP takes those features with the pose (normalised to [-1, 1] over the
pose box) and ends in a sigmoid. The image is encoded once per context, so scoring many poses of one scene
(CEM) costs one convolution pass.

Two options (``QNetConfig``), both off by default (the paper's network), for fixtures that must stand within
less than a context pixel of where they funnel to (the peg's wall: docs/outer_loop.md has the numbers).
``relative_pose``: the head sees only ``pose - anchor(keypoints)``, one learned linear map of the keypoints, so
the reward's landscape is one function of the offset shared by every context and the image's only job is to say
where it is centred. ``strides (1, 1, 1)`` computes the keypoints at the image's resolution, which is what a
centroid over a few pixels needs.

Training (``fit``): regression of Q_w on the observed R^f of (context, pose, R^f) triples, Adam. The paper says
regression; we minimise the cross-entropy between Q_w and R^f (R^f as a soft target in [0, 1]), whose minimiser
is the same conditional mean as squared error's, because squared error through the sigmoid saturates on rounds
that are mostly 0 and passes no gradient back (docs/outer_loop.md). The history keeps both losses per epoch. ``best_pose``: the argmax over poses by CEM (``fixture_bench.outer.cem``).
Torch on the CPU (or wherever the module is moved); no simulator import.
"""

from __future__ import annotations

import dataclasses
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from fixture_bench.bandits.algorithms import _check_box
from fixture_bench.io import atomic_write_bytes
from fixture_bench.learners.runlog import load_torch_file
from fixture_bench.outer.cem import CEMConfig, CEMResult, cem_maximize

FORMAT = "fixture_bench.qnet/1"
IMAGE_HW = (60, 80)
"""Height and width of the context image (``ContextCameraConfig``'s default 60 x 80)."""


@dataclass(frozen=True)
class QNetConfig:
    """The network's shape and input scaling (saved with the weights)."""

    channels: tuple[int, int, int] = (16, 32, 32)
    """Output channels of the three convolutions (5x5 stride 2, 3x3 stride 2, 3x3 stride 1)."""
    hidden: int = 128
    """Width of the MLP's two hidden layers."""
    depth_scale_m: float = 0.05
    """Metres of height above the table that map to 1.0 at the input."""
    strides: tuple[int, int, int] = (2, 2, 1)
    """Strides of the three convolutions. ``(1, 1, 1)`` keeps the keypoints' feature maps at the image's 60 x 80:
    the peg's wall must stand within a band ~1.5 mm wide at the hole, less than a pixel (2.3 mm at the box's top),
    which only a centroid over the hole's pixels resolves (see the module docstring)."""
    relative_pose: bool = False
    """Q_w = head(pose - anchor(image)): the image enters only through an anchor, a learned linear map of the
    keypoints (normalised pose units), so the reward's landscape over poses has the same shape in every context,
    shifted with the hole (the fixture's good pose moves with what it funnels toward). Off: the paper's
    head(image features, pose) (see the module docstring)."""

    def __post_init__(self):
        if len(self.channels) != 3 or any(isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in self.channels):
            raise ValueError(f"QNetConfig.channels must be three ints >= 1, got {self.channels!r}")
        if len(self.strides) != 3 or any(isinstance(c, bool) or not isinstance(c, int) or c not in (1, 2) for c in self.strides):
            raise ValueError(f"QNetConfig.strides must be three ints, each 1 or 2, got {self.strides!r}")
        if not isinstance(self.relative_pose, bool):
            raise ValueError(f"QNetConfig.relative_pose must be a bool, got {self.relative_pose!r}")
        if isinstance(self.hidden, bool) or not isinstance(self.hidden, int) or self.hidden < 1:
            raise ValueError(f"QNetConfig.hidden must be an int >= 1, got {self.hidden!r}")
        if not (isinstance(self.depth_scale_m, (int, float)) and math.isfinite(self.depth_scale_m) and self.depth_scale_m > 0):
            raise ValueError(f"QNetConfig.depth_scale_m must be a finite number > 0 (metres), got {self.depth_scale_m!r}")


@dataclass(frozen=True)
class FitConfig:
    """Settings of one regression fit."""

    epochs: int = 40
    """Passes over the triples."""
    lr: float = 1e-3
    """Adam's learning rate."""
    batch: int = 128
    """Triples per gradient step (a scene's triples go into the same steps, see ``QNet.fit``)."""
    weight_decay: float = 0.0
    """Adam's L2 weight decay."""
    seed: int = 0
    """Seed of the triples' shuffling."""

    def __post_init__(self):
        for k in ("epochs", "batch"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"FitConfig.{k} must be an int >= 1, got {v!r}")
        if not (isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"FitConfig.lr must be a finite number > 0, got {self.lr!r}")
        if not (isinstance(self.weight_decay, (int, float)) and math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise ValueError(f"FitConfig.weight_decay must be a finite number >= 0, got {self.weight_decay!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"FitConfig.seed must be an int >= 0, got {self.seed!r}")


class SpatialSoftArgmax(nn.Module):
    """(B, C, H, W) feature maps -> (B, 2C): each channel's expected (x, y) position in [-1, 1]."""

    def __init__(self, h: int, w: int):
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w), indexing="ij")
        self.register_buffer("xs", xs.reshape(-1), persistent=False)
        self.register_buffer("ys", ys.reshape(-1), persistent=False)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        b, c = f.shape[:2]
        p = torch.softmax(f.reshape(b, c, -1), dim=-1)
        return torch.cat([(p * self.xs).sum(-1), (p * self.ys).sum(-1)], dim=1)


class QNet(nn.Module):
    """Q_w(context depth image, fixture pose) -> predicted R^f in [0, 1], for poses in ``[pose_low, pose_high]``."""

    def __init__(self, pose_low, pose_high, cfg: QNetConfig = QNetConfig(), seed: int = 0):
        super().__init__()
        lo, hi = _check_box(pose_low, pose_high)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        self.cfg = cfg
        self.seed = seed
        self.dim = int(lo.size)
        self.register_buffer("pose_low", torch.as_tensor(lo, dtype=torch.float32))
        self.register_buffer("pose_high", torch.as_tensor(hi, dtype=torch.float32))
        c1, c2, c3 = cfg.channels
        s1, s2, s3 = cfg.strides
        with torch.random.fork_rng(devices=[]):  # seeded initial weights without touching the global generator
            torch.manual_seed(seed)
            self.conv = nn.Sequential(
                nn.Conv2d(1, c1, 5, stride=s1, padding=2), nn.ReLU(),
                nn.Conv2d(c1, c2, 3, stride=s2, padding=1), nn.ReLU(),
                nn.Conv2d(c2, c3, 3, stride=s3, padding=1),
            )
            h, w = IMAGE_HW
            for st in cfg.strides:  # each convolution's output size, ceil(n / stride) with these paddings
                h, w = -(-h // st), -(-w // st)
            self.keypoints = SpatialSoftArgmax(h, w)
            if cfg.relative_pose:
                self.image_fc, self.anchor = None, nn.Linear(2 * c3, self.dim)
            else:
                self.image_fc, self.anchor = nn.Sequential(nn.Linear(3 * c3, cfg.hidden), nn.ReLU()), None
            self.head = nn.Sequential(
                nn.Linear(self.dim if cfg.relative_pose else cfg.hidden + self.dim, cfg.hidden), nn.ReLU(),
                nn.Linear(cfg.hidden, cfg.hidden), nn.ReLU(),
                nn.Linear(cfg.hidden, 1),
            )
        self.fit_history: list[dict] = []

    # -- inputs ------------------------------------------------------------------------------- #
    def _device(self) -> torch.device:
        return self.pose_low.device

    def check_contexts(self, depth) -> torch.Tensor:
        """Depth images ``(n, 60, 80)`` or ``(n, 1, 60, 80)`` (or one ``(60, 80)``), metres -> float32 ``(n, 60, 80)``."""
        d = torch.as_tensor(depth, dtype=torch.float32, device=self._device())
        if d.dim() == 2:
            d = d[None]
        if d.dim() == 4 and d.shape[1] == 1:
            d = d[:, 0]
        if d.dim() != 3 or tuple(d.shape[1:]) != IMAGE_HW:
            raise ValueError(f"context depth must have shape (n, {IMAGE_HW[0]}, {IMAGE_HW[1]}) (metres, as fixture_context() "
                             f"returns), got {tuple(torch.as_tensor(depth).shape)}")
        if not torch.isfinite(d).all() or (d < 0).any():
            raise ValueError("context depth must be finite and >= 0 (metres)")
        return d

    def check_poses(self, poses) -> torch.Tensor:
        """Poses ``(n, d)`` inside the pose box -> float32 tensor."""
        p = torch.as_tensor(poses, dtype=torch.float32, device=self._device())
        if p.dim() == 1:
            p = p[None]
        if p.dim() != 2 or p.shape[1] != self.dim:
            raise ValueError(f"poses must have shape (n, {self.dim}), got {tuple(p.shape)}")
        if not torch.isfinite(p).all():
            raise ValueError("poses must be finite")
        tol = 1e-5 * (self.pose_high - self.pose_low)
        out = (p < self.pose_low - tol) | (p > self.pose_high + tol)
        if out.any():
            i, j = (int(v) for v in torch.nonzero(out)[0])
            raise ValueError(f"pose {p[i].tolist()} is outside the pose box: dimension {j} = {p[i, j].item()!r} not in "
                             f"[{self.pose_low[j].item()!r}, {self.pose_high[j].item()!r}]")
        return p

    def normalise_poses(self, p: torch.Tensor) -> torch.Tensor:
        return 2.0 * (p - self.pose_low) / (self.pose_high - self.pose_low) - 1.0

    # -- the network -------------------------------------------------------------------------- #
    def encode(self, depth: torch.Tensor) -> torch.Tensor:
        """Checked depth ``(n, 60, 80)`` -> image features: ``(n, hidden)``, or with ``relative_pose`` the anchor
        ``(n, d)`` in normalised pose units."""
        table = depth.flatten(1).median(dim=1).values
        height = (table[:, None, None] - depth) / self.cfg.depth_scale_m
        f = self.conv(height[:, None])
        kp = self.keypoints(f)
        if self.anchor is not None:
            return self.anchor(kp)
        return self.image_fc(torch.cat([kp, f.mean(dim=(2, 3))], dim=1))

    def logit_from_features(self, feats: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        """Image features (``encode``'s) and checked poses ``(n, d)`` -> the logit of the predicted R^f ``(n,)``."""
        pose = self.normalise_poses(poses)
        if self.anchor is not None:
            return self.head(pose - feats)[:, 0]
        return self.head(torch.cat([feats, pose], dim=1))[:, 0]

    def q_from_features(self, feats: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        """Image features (``encode``'s) and checked poses ``(n, d)`` -> predicted R^f ``(n,)``."""
        return torch.sigmoid(self.logit_from_features(feats, poses))

    def forward(self, depth, poses) -> torch.Tensor:
        """Q_w for ``n`` (context, pose) pairs: depth ``(n, 60, 80)`` metres, poses ``(n, d)`` -> ``(n,)``."""
        d, p = self.check_contexts(depth), self.check_poses(poses)
        if len(d) != len(p):
            raise ValueError(f"{len(d)} contexts but {len(p)} poses")
        return self.q_from_features(self.encode(d), p)

    # -- training ----------------------------------------------------------------------------- #
    def fit(self, contexts, context_index, poses, rewards, cfg: FitConfig = FitConfig()) -> list[dict]:
        """Regress Q_w on triples: ``contexts`` ``(C, 60, 80)`` (distinct scenes, metres), ``context_index``
        ``(N,)`` ints in ``[0, C)`` naming each triple's scene, ``poses`` ``(N, d)`` in the pose box, ``rewards``
        ``(N,)`` observed R^f in [0, 1]. Returns (and appends to ``fit_history``) the mean loss per epoch."""
        ctx = self.check_contexts(contexts)
        p = self.check_poses(poses)
        idx = torch.as_tensor(np.asarray(context_index), device=self._device())
        if idx.dtype not in (torch.int32, torch.int64) or idx.dim() != 1:
            raise ValueError(f"context_index must be a 1-D array of ints, got dtype {idx.dtype}, shape {tuple(idx.shape)}")
        idx = idx.long()
        r = torch.as_tensor(rewards, dtype=torch.float32, device=self._device()).reshape(-1)
        n = len(p)
        if n == 0 or len(idx) != n or len(r) != n:
            raise ValueError(f"context_index, poses and rewards must have the same length >= 1; got {len(idx)}, {n}, {len(r)}")
        if int(idx.min()) < 0 or int(idx.max()) >= len(ctx):
            raise ValueError(f"context_index must be in [0, {len(ctx)}); got values from {int(idx.min())} to {int(idx.max())}")
        if not torch.isfinite(r).all() or (r < 0).any() or (r > 1).any():
            raise ValueError("rewards (R^f) must be finite and in [0, 1]")
        opt = torch.optim.Adam(self.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        gen = torch.Generator().manual_seed(cfg.seed)
        history = []
        self.train()
        n_ctx = len(ctx)
        for epoch in range(cfg.epochs):
            # Batches are filled scene by scene (scenes in random order, a scene's triples shuffled among
            # themselves), so a step encodes as few images as it can: the convolutions are the cost.
            ctx_rank = torch.randperm(n_ctx, generator=gen).to(self._device())[idx]
            jitter = torch.rand(n, generator=gen).to(self._device())
            perm = torch.argsort(ctx_rank.double() + jitter.double())
            total, sq = 0.0, 0.0
            for s in range(0, n, cfg.batch):
                b = perm[s:s + cfg.batch]
                uniq, inv = torch.unique(idx[b], return_inverse=True)
                logit = self.logit_from_features(self.encode(ctx[uniq])[inv], p[b])
                loss = F.binary_cross_entropy_with_logits(logit, r[b])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(b)
                sq += float(((torch.sigmoid(logit.detach()) - r[b]) ** 2).sum())
            history.append({"epoch": len(self.fit_history) + epoch, "bce": total / n, "mse": sq / n})
        self.eval()
        self.fit_history.extend(history)
        return history

    # -- the argmax --------------------------------------------------------------------------- #
    @torch.no_grad()
    def best_pose(self, context, cem_cfg: CEMConfig = CEMConfig(), seed: int = 0,
                  feasible: Optional[Callable[[np.ndarray], np.ndarray]] = None) -> CEMResult:
        """The pose maximising Q_w for one context ``(60, 80)``, by CEM over the pose box. ``feasible``: poses
        ``(M, d)`` -> ``(M,)`` bool, the scene's ``fixture_pose_feasible``; given, the argmax is over the poses that
        can be placed (an infeasible pose scores R^f = 0 in the outer loop before any run): each infeasible sample
        scores Q - 1, below every feasible one."""
        d = self.check_contexts(context)
        if len(d) != 1:
            raise ValueError(f"best_pose takes one context, got {len(d)}")
        feats = self.encode(d)

        def objective(x: np.ndarray) -> np.ndarray:
            poses = torch.as_tensor(x, dtype=torch.float32, device=self._device())
            q = self.q_from_features(feats.expand(len(poses), -1), poses).double().cpu().numpy()
            if feasible is None:
                return q
            ok = np.asarray(feasible(x), dtype=bool).reshape(-1)
            if ok.shape != q.shape:
                raise ValueError(f"feasible returned shape {ok.shape} for {len(q)} poses")
            return np.where(ok, q, q - 1.0)

        return cem_maximize(objective, self.pose_low.cpu().numpy(), self.pose_high.cpu().numpy(), cem_cfg, seed)

    # -- files -------------------------------------------------------------------------------- #
    def save(self, path, *, overwrite: bool = False) -> Path:
        """Write the weights, config, pose box and fit history atomically (a temporary file, then a hard link
        that fails if ``path`` exists; ``overwrite=True`` replaces it)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {"format": FORMAT, "config": dataclasses.asdict(self.cfg), "seed": self.seed,
                   "pose_low": self.pose_low.cpu().tolist(), "pose_high": self.pose_high.cpu().tolist(),
                   "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()},
                   "fit_history": list(self.fit_history)}
        buf = io.BytesIO()
        torch.save(payload, buf)
        atomic_write_bytes(path, buf.getvalue(), overwrite=overwrite, what="Q-network file")
        return path

    @classmethod
    def load(cls, path, map_location: Optional[str] = "cpu") -> "QNet":
        """A network saved by ``save`` (tensors and plain data only: loaded with ``weights_only=True``); a file that does
        not load so is one ``ValueError`` naming it (``fixture_bench.learners.runlog.load_torch_file``)."""
        payload = load_torch_file(path, "Q-network file")
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            raise ValueError(f"{path}: not a Q-network file (format {payload.get('format') if isinstance(payload, dict) else None!r}, "
                             f"expected {FORMAT!r})")
        # a field missing from the file (written before the field existed) takes its default, the network it was
        cfg = QNetConfig(**{k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in payload["config"].items()})
        net = cls(payload["pose_low"], payload["pose_high"], cfg, seed=payload["seed"])
        net.load_state_dict(payload["state_dict"])
        net.fit_history = list(payload["fit_history"])
        net.eval()
        return net if map_location in (None, "cpu") else net.to(map_location)
