"""The 3DGC encoder's output: per-layer features at their own resolution, and the heads' first layers on them."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from fsnet.ops import flat_index, gather_points, gather_sum_, use_native


class _LevelBlock(NamedTuple):
    """One encoder level's layers, as a block of columns of the concatenated per-point feature.

    Attributes:
        x: (B, N_l, C_l) the level's layers concatenated.
        col: first column of the block in the concatenated feature.
        index: (B, M) rows of ``x`` at the output points; None: all rows (level 0 without an index).
    """

    x: Tensor
    col: int
    index: Tensor | None

    @property
    def gather_first(self) -> bool:
        """Gather the rows and project them, rather than project all the level's points and gather the
        results: where the output has no more points than the level (or is the level itself)."""
        return self.index is None or self.index.shape[1] < self.x.shape[1]


@dataclass
class _ProjectionPlan:
    """The index work of one :meth:`PointFeatures.project` call, shared by all its weights.

    Attributes:
        rows: M, output points per object.
        direct: levels projected on their gathered rows (:attr:`_LevelBlock.gather_first`).
        direct_rows: per direct level, (B, M, C_l) its rows at the output points.
        tabled: levels projected on their own points into one stacked table, gathered afterwards.
        bag: per tabled level, (B * M,) the table row of each output point.
        bias_rows: (B * M,) the table row of each output point's object bias (stacked after the levels).
    """

    rows: int
    direct: list[_LevelBlock]
    direct_rows: list[Tensor]
    tabled: list[_LevelBlock]
    bag: list[Tensor]
    bias_rows: Tensor


def _stacked_projections(tabled: list[_LevelBlock], weight: Tensor, bias: Tensor | None) -> Tensor:
    """One table of rows ``x @ weight[:, cols]^T`` for every level block in ``tabled``, then the ``bias``
    rows (B, C_out) if given: (sum of B * N_l [+ B], C_out).

    Without autograd the matmuls write into the table directly; with it they are concatenated (``out=``
    does not record gradients), which costs one more pass over the table.
    """
    blocks = [(x.reshape(-1, x.shape[-1]), weight[:, col : col + x.shape[-1]].t()) for x, col, _ in tabled]
    tail = [] if bias is None else [bias]
    needs_grad = weight.requires_grad or (bias is not None and bias.requires_grad)
    if torch.is_grad_enabled() and (needs_grad or any(x.requires_grad for x, _ in blocks)):
        return torch.cat([x @ w_t for x, w_t in blocks] + tail)
    rows = sum(x.shape[0] for x, _ in blocks) + sum(t.shape[0] for t in tail)
    table = weight.new_empty(rows, weight.shape[0])
    start = 0
    for x, w_t in blocks:
        torch.mm(x, w_t, out=table[start : start + x.shape[0]])
        start += x.shape[0]
    if tail:
        table[start:].copy_(bias)
    return table


@dataclass
class PointFeatures:
    """Per-layer features at their own resolution, plus what nearest upsampling needs.

    Attributes:
        features: per layer, (B, N_l, C_l) at the resolution of its level.
        levels: level of each layer (0 = the input points); layers of one level are adjacent.
        points: per level, (B, N_l, 3) (centred input frame).
        up_index: per level, (B, N_0) index of the nearest level-l point of every input point
            (None for level 0).
        global_feature: (B, C_last), max over points of the last layer.
        backend: how :meth:`project` gathers (one of :data:`~fsnet.ops.backend.KERNEL_BACKENDS`; speed only).
    """

    features: list[Tensor]
    levels: list[int]
    points: list[Tensor]
    up_index: list[Tensor | None]
    global_feature: Tensor
    backend: str = "auto"
    _concat: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def channels(self) -> int:
        """Width of the concatenated per-point feature."""
        return sum(f.shape[-1] for f in self.features)

    def _level_to_input(self, level: int, index: Tensor | None) -> Tensor | None:
        up = self.up_index[level]
        if up is None:
            return index
        return up if index is None else up.gather(1, index)

    def dense(self, index: Tensor | None = None) -> Tensor:
        """Straightforward per-point feature: every layer upsampled to the input points and concatenated.

        Args:
            index: optional (B, M) indices into the input points.

        Returns:
            (B, M or N_0, channels).
        """
        parts = []
        for f, lvl in zip(self.features, self.levels, strict=True):
            idx = self._level_to_input(lvl, index)
            parts.append(f if idx is None else gather_points(f, idx))
        return torch.cat(parts, dim=-1)

    def project(
        self,
        weights: Tensor | Sequence[Tensor],
        index: Tensor | None = None,
        biases: Tensor | Sequence[Tensor | None] | None = None,
        relu: bool = False,
        extra: Sequence[Sequence[tuple[Tensor, Tensor]]] | None = None,
    ) -> Tensor | list[Tensor]:
        """``dense(index) @ weight^T + bias`` computed per resolution: W . upsample(f) = upsample(W . f).

        Each encoder level's block of columns is applied on that level's points and gathered afterwards
        (all gathered terms and the bias in one ``embedding_bag`` sum); where ``index`` selects fewer
        points than a level has, that level is gathered first and projected afterwards. Several linear maps
        on the same points share the concatenation and index work (:meth:`_plan`). Without autograd and with
        the native kernels, the gathered sum and the ReLU are one pass over the output that the matmuls wrote
        (:func:`~fsnet.ops.gather_sum_`).

        Args:
            weights: (C_out, channels), or a sequence of such matrices (C_out may differ).
            index: optional (B, M) indices into the input points.
            biases: per weight, optional (B, C_out) per-object bias (e.g. the layer's bias plus its
                one-hot block times the one-hot).
            relu: apply ReLU to the result.
            extra: per weight, further per-point terms ``x @ w^T`` added before the ReLU, as
                (x (B, M or N_0, E), w (C_out, E)) pairs (e.g. the rotation decoders' coordinates input).

        Returns:
            (B, M or N_0, C_out), or a list of those when ``weights`` is a sequence.
        """
        single = isinstance(weights, Tensor)
        weights = [weights] if single else list(weights)
        if biases is None or isinstance(biases, Tensor):
            biases = [biases] * len(weights)
        extra = [[] for _ in weights] if extra is None else [list(terms) for terms in extra]
        for w in weights:
            if w.dim() != 2 or w.shape[1] != self.channels:
                raise ValueError(f"project: expected weight (C_out, {self.channels}), got {tuple(w.shape)}")
        plan = self._plan(index)
        b = self.features[0].shape[0]
        outs = [
            self._project_one(plan, w, bias, terms, relu).view(b, plan.rows, -1)
            for w, bias, terms in zip(weights, biases, extra, strict=True)
        ]
        return outs[0] if single else outs

    def _level_blocks(self, index: Tensor | None) -> list[_LevelBlock]:
        """The layers grouped by level (adjacent layers of one level concatenated), each with its rows at
        the output points. The concatenations are cached: the heads that project the same features share
        them."""
        blocks, i = [], 0
        while i < len(self.features):
            j = i
            while j < len(self.features) and self.levels[j] == self.levels[i]:
                j += 1
            key = (i, j, torch.is_grad_enabled())  # a concatenation made without autograd has no graph
            if key not in self._concat:
                self._concat[key] = self.features[i] if j == i + 1 else torch.cat(self.features[i:j], dim=-1)
            col = sum(f.shape[-1] for f in self.features[:i])
            blocks.append(_LevelBlock(self._concat[key], col, self._level_to_input(self.levels[i], index)))
            i = j
        return blocks

    def _plan(self, index: Tensor | None) -> _ProjectionPlan:
        """Which levels are gathered first and which tabled, their gathered rows and the table's indices."""
        blocks = self._level_blocks(index)
        rows = index.shape[1] if index is not None else self.up_index_size()
        direct = [blk for blk in blocks if blk.gather_first]
        tabled = [blk for blk in blocks if not blk.gather_first]
        direct_rows = [blk.x if blk.index is None else gather_points(blk.x, blk.index) for blk in direct]
        bag, offset = [], 0
        for blk in tabled:
            bag.append(flat_index(blk.index, blk.x.shape[1]).reshape(-1) + offset)
            offset += blk.x.shape[0] * blk.x.shape[1]
        b = self.features[0].shape[0]
        bias_rows = (torch.arange(b, device=self.features[0].device) + offset).repeat_interleave(rows)
        return _ProjectionPlan(rows, direct, direct_rows, tabled, bag, bias_rows)

    @staticmethod
    def _direct_terms(
        plan: _ProjectionPlan, weight: Tensor, extra: list[tuple[Tensor, Tensor]]
    ) -> list[tuple[Tensor, Tensor]]:
        """The (rows (B * M, E), w^T (E, C_out)) products summed into the output as matmuls: the gathered-first
        levels with their block of ``weight``, then the ``extra`` terms."""
        levels = [
            (rows.reshape(-1, blk.x.shape[-1]), weight[:, blk.col : blk.col + blk.x.shape[-1]].t())
            for blk, rows in zip(plan.direct, plan.direct_rows, strict=True)
        ]
        return levels + [(x.reshape(-1, x.shape[-1]), w_x.t()) for x, w_x in extra]

    def _project_one(
        self,
        plan: _ProjectionPlan,
        weight: Tensor,
        bias: Tensor | None,
        extra: list[tuple[Tensor, Tensor]],
        relu: bool,
    ) -> Tensor:
        """One linear map of :meth:`project`: (B * M, C_out)."""
        cols = list(plan.bag)
        if bias is not None and plan.tabled:
            cols.append(plan.bias_rows)
        table = _stacked_projections(plan.tabled, weight, bias) if plan.tabled else None
        direct_terms = self._direct_terms(plan, weight, extra)
        inputs = [weight, bias, table, *(x for term in direct_terms for x in term)]
        needs_grad = torch.is_grad_enabled() and any(x is not None and x.requires_grad for x in inputs)
        fused = bool(plan.tabled and direct_terms) and not needs_grad and use_native(self.backend, table, weight)
        out = None
        if plan.tabled and not fused:
            # The gathered sum (with the bias) first; the direct levels' matmuls then accumulate into it
            # (addmm_: the GEMM adds to its output), which saves a pass over the (B * M, C_out) result.
            out = F.embedding_bag(torch.stack(cols, dim=1), table, mode="sum")
        elif not plan.tabled and bias is not None:
            out = bias.repeat_interleave(plan.rows, dim=0)
        for rows, w_t in direct_terms:
            if out is None:
                out = rows @ w_t
            elif out.dtype == rows.dtype:
                out.addmm_(rows, w_t)
            else:  # out is a bfloat16 autocast product: in-place addmm_ is not autocast, the copy is
                out = torch.addmm(out, rows, w_t)
        if fused:  # the matmuls wrote out; the gathered rows and the ReLU in one pass over it
            out = out.to(table.dtype)  # a bfloat16 autocast matmul's output: the kernel adds in float32
            gather_sum_(out, table, torch.stack(cols, dim=1), relu)
        elif relu:
            out = F.relu(out, inplace=not needs_grad)
        return out

    def up_index_size(self) -> int:
        """N_0, the number of input points."""
        for f, lvl in zip(self.features, self.levels, strict=True):
            if lvl == 0:
                return f.shape[1]
        return self.up_index[1].shape[1]
