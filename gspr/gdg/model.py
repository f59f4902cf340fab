"""The GSPR network: 3D-GCN backbone, positional MLP, transformer, NetVLAD.

Input is (B, points, 59) voxel rows; output (B, descriptor_dim) unit vectors. Stages, with the ``gspr`` sizes:
normalise xyz -> kNN(25) -> conv1 56->64 -> pool 1/4 -> kNN -> conv2 64->128, conv3 128->256 -> pool 1/4 ->
kNN -> conv4 256->512 -> + MLP(raw xyz) -> conv5, conv6 512->512 -> transformer encoder layer -> NetVLAD -> L2.

Pooling keeps a random subset, also at test time (as GSPR's code does). Here each cloud draws its own subset: in eval
mode from a generator seeded by a hash of the cloud's rows (of the columns a turn about z leaves alone), so a
scene always gets the same descriptor whatever else is in the batch, and at whatever heading; or, with
``ModelConfig.pool_order = "spatial"``, the points of lowest spatial priority (gspr.gdg.sampling) of the cloud
as given, before any heading turn, so that a slightly perturbed cloud keeps nearly the same points; in training
mode from the generator passed in (or torch's global one). The reference shares one permutation across the batch.
Three additions are off in the paper presets: heading pooling, averaged pooling draws (ModelConfig.headings,
ModelConfig.pool_draws; docs/descriptor.md) and colour standardisation (ModelConfig.color_norm).
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from gspr.gdg.augment import rotate_rows_z
from gspr.gdg.config import FEATURE_GROUPS, ModelConfig
from gspr.gdg.layers import Graph, GraphConv, gather_rows, max_pool
from gspr.gdg.netvlad import NetVLAD
from gspr.gdg.photometric import DC_COLUMNS, standardize_colors
from gspr.gdg.sampling import SpatialPriority, cell_priorities, lowest, lowest_of
from gspr.gdg.voxelize import cell_keys
from gspr.mgs.scene import ROW_WIDTH

#: guards the division in pc_normalize for a degenerate cloud whose points all coincide.
_NORMALISE_EPS = 1e-12


def pc_normalize(xyz: torch.Tensor) -> torch.Tensor:
    """Centre each cloud on its mean and divide by its largest radius (3D-GCN's pc_normalize)."""
    centred = xyz - xyz.mean(dim=1, keepdim=True)
    radius = centred.norm(dim=-1, keepdim=True).amax(dim=1, keepdim=True)
    return centred / radius.clamp_min(_NORMALISE_EPS)


#: the columns of a row that a turn about z leaves bit-identical (z, log-scales, SH DC terms, opacity):
#: seeding from them gives a cloud and its turned copies the same pooling subset (gspr.gdg.augment).
_YAW_FIXED_COLUMNS = [2, 3, 4, 5, *DC_COLUMNS, ROW_WIDTH - 1]


def cloud_generator(rows: torch.Tensor, columns: list[int] = _YAW_FIXED_COLUMNS, draw: int = 0) -> torch.Generator:
    """A CPU generator seeded from the bytes of one cloud's ``columns`` (by default the yaw-invariant ones);
    ``draw`` > 0 gives further independent subsets of the same cloud."""
    data = rows[:, columns].detach().to("cpu", torch.float32).contiguous().numpy().tobytes()
    if draw:
        data += int(draw).to_bytes(8, "little")
    seed = int.from_bytes(hashlib.blake2b(data, digest_size=8).digest(), "little") & ((1 << 63) - 1)
    return torch.Generator().manual_seed(seed)


class GDGModel(nn.Module):
    """GSPR's global descriptor generator; ``config`` fixes every size (see :mod:`gspr.gdg.config`)."""

    def __init__(self, config: ModelConfig | None = None):
        super().__init__()
        self.config = config = config or ModelConfig()
        self.meta: dict = {}  # facts a loaded checkpoint carries (epoch, recall, data)
        c1, c2, c3, c4 = config.channels

        def conv(cin: int, cout: int) -> GraphConv:
            return GraphConv(cin, cout, config.support, fused=config.fused_conv, chunk_elements=config.conv_chunk_elements)

        self.conv1, self.conv2, self.conv3, self.conv4 = conv(config.in_features, c1), conv(c1, c2), conv(c2, c3), conv(c3, c4)
        self.position = nn.Sequential(nn.Linear(3, config.position_hidden), nn.ReLU(), nn.Linear(config.position_hidden, c4))
        self.conv5, self.conv6 = conv(c4, c4), conv(c4, c4)
        self.transformer = nn.ModuleList(
            nn.TransformerEncoderLayer(
                d_model=c4, nhead=config.heads, dim_feedforward=config.ffn, dropout=0.0,
                activation="relu", batch_first=True, norm_first=False,
            )
            for _ in range(config.transformer_layers)
        )
        self.vlad = NetVLAD(c4, config.clusters, config.descriptor_dim, gating=config.gating)
        keep = torch.ones(ROW_WIDTH - 3)
        for name in config.ablate:
            lo, hi = FEATURE_GROUPS[name]
            keep[max(lo, 3) - 3 : max(hi, 3) - 3] = 0.0
        self.register_buffer("feature_keep", keep, persistent=False)  # not in state_dict: older files still load
        # pooling seeds come from columns the network sees (z always builds the graph), so withheld ones change
        # nothing; under colour standardisation not from colours either, so a relit cloud draws the same subsets
        self._seed_columns = [c for c in _YAW_FIXED_COLUMNS if (c < 3 or keep[c - 3] > 0)
                              and not (config.color_norm and c in DC_COLUMNS)]

    def _pool_orders(self, rows: torch.Tensor, generator: torch.Generator | None,
                     draw: int = 0) -> list[list[torch.Tensor]]:
        """Per cloud, the kept-point indices of both poolings (eval mode: subset number ``draw`` of the cloud)."""
        n1 = self.config.cloud_points
        n2 = n1 // self.config.pool_rate
        n3 = n2 // self.config.pool_rate
        if not self.training and self.config.pool_order in ("spatial", "cell"):
            return [self._spatial_orders(cloud, draw, n2, n3) for cloud in rows]
        orders = []
        for cloud in rows:
            gen = cloud_generator(cloud, self._seed_columns, draw) if not self.training else generator
            pools = [torch.randperm(n1, generator=gen)[:n2], torch.randperm(n2, generator=gen)[:n3]]
            if self.training and cloud.shape[0] > self.config.points:  # each draw its own rows of the sample
                pools.insert(0, torch.randperm(cloud.shape[0], generator=gen)[: self.config.points])
            orders.append(pools)
        return orders

    def _spatial_orders(self, cloud: torch.Tensor, draw: int, n2: int, n3: int) -> list[torch.Tensor]:
        """Both poolings' kept points by spatial priority; the ``copies`` repeats of a row are told apart by
        shifting each copy's cells, so they rank independently."""
        xyz = cloud[:, :3].detach().to("cpu", torch.float64).numpy()
        if self.config.pool_order == "cell":  # copies == 1 (checked by ModelConfig)
            voxel = self.config.voxel
            keys = cell_keys(xyz, voxel.initial_size, voxel)
            keep0 = lowest_of(cell_priorities(keys, 3 * draw + 10), self.config.points)
            keep1 = lowest_of(cell_priorities(keys[keep0], 3 * draw + 11), n2)
            keep2 = lowest_of(cell_priorities(keys[keep0][keep1], 3 * draw + 12), n3)
            return [torch.from_numpy(k.astype(np.int64)) for k in (keep0, keep1, keep2)]
        copies = self.config.copies
        tiled = np.concatenate([xyz + 1000.0 * k for k in range(copies)]) if copies > 1 else xyz
        cells = SpatialPriority(*self.config.voxel.priority_cells_m)
        keep1 = lowest(tiled, n2, 2 * draw + 11, cells)
        keep2 = lowest(tiled[keep1], n3, 2 * draw + 12, cells)
        return [torch.from_numpy(keep1.astype(np.int64)), torch.from_numpy(keep2.astype(np.int64))]

    def forward(self, rows: torch.Tensor, generator: torch.Generator | None = None, draws: int = 1) -> torch.Tensor:
        """(B, points, 59) -> (B, descriptor_dim) L2-normalised descriptors: the sum over ``config.headings`` turns
        of the cloud and, in eval mode, over ``config.pool_draws`` pooling subsets, normalised. In training mode
        over ``draws`` random subsets; given the whole voxel sample (``input_rows`` rows, more than ``points``),
        each of them keeps its own random ``points`` rows, as each inference draw of the cell order does."""
        cfg = self.config
        if draws < 1:
            raise ValueError(f"draws must be >= 1, got {draws}")
        if not self.training:
            counts = {cfg.input_rows}
        else:
            counts = {cfg.points, cfg.input_rows} if draws > 1 else {cfg.points}
        if rows.ndim != 3 or rows.shape[1] not in counts or rows.shape[2] != ROW_WIDTH:
            want = " or ".join(str(c) for c in sorted(counts))
            raise ValueError(f"rows: expected (B, {want}, {ROW_WIDTH}), got {tuple(rows.shape)}")
        if cfg.color_norm:
            rows = standardize_colors(rows)
        given = rows  # spatial subsets come from the cloud as given, the same for each of its turns
        if cfg.centre_xy:
            rows = torch.cat([rows[..., :2] - rows[..., :2].mean(dim=1, keepdim=True), rows[..., 2:]], dim=-1)
        draws = draws if self.training else cfg.pool_draws
        spatial = not self.training and cfg.pool_order in ("spatial", "cell")
        if cfg.headings == 1 and draws == 1:
            return self._embed(rows, generator, 0, self._pool_orders(given, generator, 0) if spatial else None)
        b, h = rows.shape[0], cfg.headings
        yaws = torch.arange(h, dtype=rows.dtype, device=rows.device) * (2 * torch.pi / h)
        turned = rotate_rows_z(rows.unsqueeze(1).expand(b, h, *rows.shape[1:]), yaws.expand(b, h))
        turned = turned.reshape(b * h, *rows.shape[1:])

        def orders(draw: int) -> list[list[torch.Tensor]] | None:
            return [o for o in self._pool_orders(given, generator, draw) for _ in range(h)] if spatial else None

        total = sum(self._embed(turned, generator, draw, orders(draw)).reshape(b, h, -1).sum(dim=1)
                    for draw in range(draws))
        return F.normalize(total, dim=1)

    def _embed(self, rows: torch.Tensor, generator: torch.Generator | None, draw: int = 0,
               orders: list[list[torch.Tensor]] | None = None) -> torch.Tensor:
        """The network proper: (B, points, 59) -> (B, descriptor_dim) unit vectors."""
        cfg = self.config
        orders = orders if orders is not None else self._pool_orders(rows, generator, draw)
        if len(orders[0]) == 3:  # the "cell" order: this draw's own rows of the voxel sample first
            rows = _take(rows, torch.stack([o[0] for o in orders]).to(rows.device))
            orders = [o[1:] for o in orders]
        keep1 = torch.stack([o[0] for o in orders]).to(rows.device)
        keep2 = torch.stack([o[1] for o in orders]).to(rows.device)
        rows = rows.repeat(1, cfg.copies, 1)
        raw, features = rows[..., :3], rows[..., 3:]
        if cfg.ablate:
            features = features * self.feature_keep
        vertices = pc_normalize(raw)

        graph = Graph.build(vertices, cfg.neighbours, cfg.knn_workers)
        x = torch.relu(self.conv1(features, graph))
        x = max_pool(x, graph.index, keep1, cfg.pool_neighbours)
        vertices, raw = _take(vertices, keep1), _take(raw, keep1)

        graph = Graph.build(vertices, cfg.neighbours, cfg.knn_workers)
        x = torch.relu(self.conv2(x, graph))
        x = torch.relu(self.conv3(x, graph))
        x = max_pool(x, graph.index, keep2, cfg.pool_neighbours)
        vertices, raw = _take(vertices, keep2), _take(raw, keep2)

        graph = Graph.build(vertices, cfg.neighbours, cfg.knn_workers)
        x = torch.relu(self.conv4(x, graph))
        if "position" not in cfg.ablate:
            x = x + self.position(raw)  # raw metric xyz of the surviving points, as in GSPR
        x = torch.relu(self.conv5(x, graph))
        x = torch.relu(self.conv6(x, graph))
        for layer in self.transformer:
            x = layer(x)
        return F.normalize(self.vlad(x), dim=1)

    def describe(self, rows_batch: np.ndarray | torch.Tensor) -> np.ndarray:
        """(B, points, 59) rows -> (B, descriptor_dim) float32 descriptors, deterministic (eval mode)."""
        was_training = self.training
        device = next(self.parameters()).device
        rows = rows_batch if torch.is_tensor(rows_batch) else torch.from_numpy(np.asarray(rows_batch, dtype=np.float32))
        self.eval()
        try:
            with torch.inference_mode():
                out = self(rows.to(device=device, dtype=torch.float32))
        finally:
            self.train(was_training)
        return out.cpu().numpy()

    def with_settings(self, **changes) -> "GDGModel":
        """The same weights under a config with ``changes`` to fields that add no weights (``headings``,
        ``pool_draws``, ``ablate``); mode, device and meta are kept."""
        other = GDGModel(dataclasses.replace(self.config, **changes))
        other.load_state_dict(self.state_dict())
        other.meta = dict(self.meta)
        if hasattr(self, "weights_sha256"):  # the same stored weights (gspr.gdg.checkpoint)
            other.weights_sha256 = self.weights_sha256
        device = next(self.parameters()).device
        return other.to(device).train(self.training)

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())


def _take(values: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """values (B, N, C), keep (B, M) -> (B, M, C)."""
    return gather_rows(values, keep.unsqueeze(-1)).squeeze(2)
