"""The fine 3-DoF matcher, in the way of HC-Net: a dense stage and a recurrent refinement over correlation
look-ups, each image's BEV against the satellite of one search window (a retrieved cell).

1. Dense: a ``Retriever`` of its own (its own weights, a finer heading grid: 48 headings by default) scores
   every placement and heading of the window; its best is the start pose, on the 2 m feature grid and
   7.5 deg headings.
2. Refinement (``RefineConfig``): from the start, each of ``iterations`` steps samples the BEV's features on
   canvases at the current heading and ``lookup_headings`` around it, correlates each (the mean cosine over
   its ground pixels) with the satellite's features sampled bilinearly at a grid of shifts about the current
   position (RAFT's look-up), and the pose moves to that volume's peak plus a GRU's learned correction.

Pose: ``(col, row, heading_deg)``: the camera at feature pixel ``(col, row)`` of the satellite feature map
(feature pixel ``j``'s centre at ``j``, as ``model.nll_loss``), fractional, looking at ``heading_deg``
(clockwise from north). What differs from HC-Net, and why: docs/reference.md.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from satsfm.learned.config import RefineConfig, RetrievalModelConfig
from satsfm.learned.model import Retriever, SatelliteSpectra, best_placement, canvas_grid, canvases, template_radius


class Update(nn.Module):
    """Look-up correlations ``(B, lookup_headings, n, n)`` and the GRU's state ``(B, hidden)`` -> a pose step
    ``(B, 3)`` (feature pixels east, south; degrees) and the next state. The step is the look-up's peak
    (``peak``: its best shift and turn, to a fraction of a step) plus the GRU's correction (zero at the start
    of training)."""

    turns: torch.Tensor
    step: torch.Tensor
    scale: torch.Tensor

    def __init__(self, conf: RefineConfig) -> None:
        super().__init__()
        half = conf.lookup_headings // 2
        self.register_buffer("turns", torch.arange(-half, half + 1) * conf.lookup_heading_step_deg, persistent=False)
        self.register_buffer("step", torch.tensor([1.0, 1.0, conf.lookup_heading_step_deg]), persistent=False)
        points = (conf.lookup_points + 1) // 2
        self.encode = nn.Sequential(nn.Conv2d(conf.lookup_headings, 32, 3, padding=1), nn.ReLU(inplace=True),
                                    nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(inplace=True),
                                    nn.Flatten())  # fmt: skip
        self.gru = nn.GRUCell(32 * points * points, conf.hidden)
        self.head = nn.Linear(conf.hidden, 3)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)
        reach_deg = conf.lookup_heading_step_deg * half
        self.register_buffer("scale", torch.tensor([conf.lookup_radius_px, conf.lookup_radius_px, reach_deg]),
                             persistent=False)  # fmt: skip

    def forward(self, cosines: torch.Tensor, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        hidden = self.gru(self.encode(10.0 * cosines), hidden)
        return peak(cosines) * self.step + self.head(hidden) * self.scale, hidden


def peak(cosines: torch.Tensor) -> torch.Tensor:
    """The peak of look-up correlations ``(B, turns, n, n)`` in look-up steps from their centre, ``(B, 3)``
    (columns, rows, turns): the best point, moved along each axis to the vertex of the parabola through it
    and its two neighbours (at most half a step; none at the volume's edge or where the neighbours do not
    fall away)."""
    batch, turns, n, _ = cosines.shape
    flat = cosines.reshape(batch, -1).argmax(dim=1)
    k, p, q = flat // (n * n), (flat // n) % n, flat % n
    b = torch.arange(batch, device=cosines.device)
    centre = cosines[b, k, p, q]
    offsets = []
    for index, size, at in ((q, n, lambda i: cosines[b, k, p, i]), (p, n, lambda i: cosines[b, k, i, q]),
                            (k, turns, lambda i: cosines[b, i, p, q])):  # fmt: skip
        inside = (index > 0) & (index < size - 1)
        before, after = at((index - 1).clamp(min=0)), at((index + 1).clamp(max=size - 1))
        curve = before - 2 * centre + after
        vertex = 0.5 * (before - after) / torch.where(curve < 0, curve, -torch.ones_like(curve))
        vertex = torch.where(inside & (curve < 0), vertex.clamp(-0.5, 0.5), torch.zeros_like(vertex))
        offsets.append(index.to(cosines.dtype) - (size - 1) / 2 + vertex)
    return torch.stack(offsets, -1)


class FineMatcher(nn.Module):
    """The dense stage (``dense``, a ``Retriever``) and the refinement (``update``) on the same features."""

    def __init__(self, model: RetrievalModelConfig, refine: RefineConfig) -> None:
        super().__init__()
        self.conf, self.refine_conf = model, refine
        self.dense = Retriever(model)
        self.update = Update(refine)

    def lookup(self, bev_features: torch.Tensor, satellite: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """Correlations ``(B, lookup_headings, n, n)`` of BEV features with their ground channel
        (``Retriever.bev_features``) against satellite features ``(B, D, H, W)`` about poses ``(B, 3)``:
        ``[b, k, p, q]`` at heading ``pose + turns[k]`` and position ``pose + (q - r, p - r)`` feature pixels
        (columns, rows; ``r`` the look-up's radius). The satellite is sampled once, bilinearly, on a window
        about each pose, and each turned template correlated with it over the integer shifts."""
        batch, turns, reach = pose.shape[0], len(self.update.turns), self.refine_conf.lookup_radius_px
        headings = (pose[:, 2:3] + self.update.turns[None]).reshape(-1)
        shape = (int(bev_features.shape[-2]), int(bev_features.shape[-1]))
        grid = canvas_grid(self.conf, shape, headings).to(bev_features.dtype)
        templates, counts = canvases(bev_features, grid, turns)  # (B, turns, D, T, T)
        dim, size = templates.shape[2], templates.shape[-1]
        radius = template_radius(self.conf) + reach
        offsets = torch.arange(-radius, radius + 1, dtype=pose.dtype, device=pose.device)
        cols = pose[:, 0, None, None] + offsets[None, None, :]
        rows = pose[:, 1, None, None] + offsets[None, :, None]
        cols, rows = torch.broadcast_tensors(cols, rows)  # (B, window, window)
        height, width = satellite.shape[-2:]
        where = torch.stack([cols / (width - 1) * 2 - 1, rows / (height - 1) * 2 - 1], -1).to(satellite.dtype)
        window = F.grid_sample(satellite, where, mode="bilinear", padding_mode="zeros", align_corners=True)
        cosines = F.conv2d(window.reshape(1, batch * dim, 2 * radius + 1, 2 * radius + 1),
                           templates.reshape(batch * turns, dim, size, size), groups=batch)  # fmt: skip
        points = 2 * reach + 1
        return cosines.view(batch, turns, points, points) / counts.clamp(min=1.0)[..., None, None]

    def refine(self, bev_features: torch.Tensor, satellite: torch.Tensor, start: torch.Tensor) -> list[torch.Tensor]:
        """The poses ``(B, 3)`` after each refinement step from ``start`` (each step's look-up at the pose
        before it, held fixed, as RAFT does)."""
        pose = start.detach()
        hidden = torch.zeros(pose.shape[0], self.refine_conf.hidden, dtype=satellite.dtype, device=satellite.device)
        trajectory = []
        for _ in range(self.refine_conf.iterations):
            step, hidden = self.update(self.lookup(bev_features, satellite, pose), hidden)
            pose = pose.detach() + step
            trajectory.append(pose)
        return trajectory

    def forward(self, bev: torch.Tensor, bev_valid: torch.Tensor, satellite: torch.Tensor,
                start: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:  # fmt: skip
        """Training: the dense logits ``(B, headings, H/4, W/4)`` of BEVs ``(B, 3, h, w)`` with their ground
        ``(B, h, w)`` against satellite crops ``(B, 3, H, W)``, and the refinement's poses from ``start``."""
        bev_features = self.dense.bev_features(bev, bev_valid)
        features = self.dense.satellite_encoder(satellite)
        templates, counts = self.dense.heading_templates(bev_features)
        return self.dense.scores(features, templates, counts), self.refine(bev_features, features, start)

    @torch.no_grad()
    def dense_logits(self, bev_features: torch.Tensor, spectra: SatelliteSpectra) -> torch.Tensor:
        """Inference: the dense stage's logits ``(B, headings, H, W)`` of BEV features
        (``Retriever.bev_features``) against satellite features' spectra (once per satellite)."""
        templates, counts = self.dense.heading_templates(bev_features)
        return self.dense.scores(spectra, templates, counts)

    @torch.no_grad()
    def match(self, logits: torch.Tensor, allowed: torch.Tensor, bev_features: torch.Tensor,
              satellite: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
        """Inference: the best of dense ``logits`` where ``allowed`` (bool, both broadcast to ``(B,
        headings, H, W)``) as the start pose ``(B, 3)``, and the pose refined against satellite features
        (``(B or 1, D, H, W)``) ``(B, 3)``."""
        masked = torch.broadcast_to(logits, torch.broadcast_shapes(logits.shape, allowed.shape))
        masked = masked.masked_fill(~allowed, float("-inf"))
        heading, row, col = best_placement(masked)
        batch = masked.shape[0]
        start = torch.stack([torch.as_tensor(col), torch.as_tensor(row),
                             torch.as_tensor(heading) * (360.0 / logits.shape[1])], -1)  # fmt: skip
        start = start.to(satellite.dtype).to(satellite.device)
        bev_features = bev_features.expand(batch, -1, -1, -1)
        satellite = satellite.expand(batch, -1, -1, -1)
        return start, self.refine(bev_features, satellite, start)[-1]


def refine_loss(trajectory: list[torch.Tensor], col: torch.Tensor, row: torch.Tensor, heading_deg: torch.Tensor,
                conf: RefineConfig, resolution_m: float) -> torch.Tensor:  # fmt: skip
    """The refinement's loss: over its steps (weighted ``gamma ** (n - 1 - i)``) the mean L1 position error
    in metres (feature pixels of ``resolution_m``) plus ``heading_weight_m_per_deg`` times the heading error."""
    total = torch.zeros((), dtype=trajectory[0].dtype, device=trajectory[0].device)
    for i, pose in enumerate(trajectory):
        metres = ((pose[:, 0] - col).abs() + (pose[:, 1] - row).abs()) * resolution_m
        degrees = (torch.remainder(pose[:, 2] - heading_deg + 180.0, 360.0) - 180.0).abs()  # differentiable wrap
        weight = conf.gamma ** (len(trajectory) - 1 - i)
        total = total + weight * (metres + conf.heading_weight_m_per_deg * degrees).mean()
    return total
