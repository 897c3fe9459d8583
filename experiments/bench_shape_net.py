"""Speed of the FS-Net shape network on CPU: restructured (library) vs straightforward formulation.

The straightforward formulation (:func:`straightforward_forward`) is written here on purpose, as the
baseline: every 3DGC layer gathers the per-neighbour (B, N, k, S*C) tensors, pooling takes the max at every
point before subsampling, and the heads run on the fully upsampled and concatenated per-point features.
It uses the weights of a :class:`fsnet.models.components.fsnet_net.FSNet` and the same neighbour graphs and
point choices, so both give the same numbers (``tests/models/test_fsnet_net.py`` checks outputs and
gradients). The library's formulation runs its 3DGC neighbour max in the compiled CPU kernel
(``kernel_backend=auto``, :func:`fsnet.ops.support_max`); ``fast (torch ops)``
is the same restructured network with that max in chunked torch ops (``kernel_backend=torch``), the
fallback where no compiler is available; the ``deployment form`` is
:meth:`~fsnet.models.components.fsnet_net.FSNet.fused_for_inference` (head BatchNorms folded once). The
benchmark measures, in one run: the machine's fp32 matmul rate (at the start and at the end; the ratios use
the faster), the network's FLOPs (:func:`fsnet.utils.timing.count_flops`, matrix products only), forward
time per object at batch 1 and 32 and a training step (forward + backward + Adam) at batch 32 for the
formulations, and prints the headline last.

FLOPs. The native kernels compute some matrix products fused, where the FLOP counter cannot see them: the
3DGC direction-support products (``directions @ kernel``, 3 multiply-adds per neighbour and support column)
and the kNN and nearest-point distances. The same network in torch ops runs them as matmuls, so its count
is the network's (about 4 % more than the native run shows); the implied times use it. The headline's ratios
(deployment form, retained heap) pair every forward with a GEMM-rate measurement just before it
(:func:`fsnet.utils.timing.time_against_matmul`): this machine's rate drifts by tens of percent within
minutes. The time the deployment form spends in matrix products alone (``torch.profiler``) is printed too.

Usage::

    python experiments/bench_shape_net.py            # paper widths, 1028 points, 2 threads
    python experiments/bench_shape_net.py --quick    # fewer repeats, straightforward step at batch 8
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F
from torch import Tensor

from fsnet.models.components.fsnet_net import (
    FSNet,
    count_parameters,
    head_points,
    predicted_object_mask,
    residual_outputs,
)
from fsnet.models.components.gcn3d import GCN3DEncoder, PointFeatures, Topology
from fsnet.ops import gather_points, native_kernel_error
from fsnet.utils.allocator import retain_freed_memory
from fsnet.utils.timing import count_flops, matmul_rate, matmul_seconds, time_against_matmul, time_call

# ------------------------------------------------------------------------------ straightforward network


def _naive_support_max(
    directions: Tensor, kernel: Tensor, neighbors: Tensor, supports: int, support: Tensor | None
) -> Tensor:
    """sum_s max_j ReLU(cos) [* gathered support feature], on the full (B, N, k, S*C) tensor."""
    b, n, k, _ = directions.shape
    theta = F.relu(directions @ kernel)  # (B, N, k, S*C)
    if support is not None:
        theta = theta * gather_points(support, neighbors)
    return theta.view(b, n, k, supports, -1).max(dim=2)[0].sum(dim=2)


def _naive_encode(enc: GCN3DEncoder, topo: Topology) -> PointFeatures:
    def conv(layer, lvl, x):
        d, nbr = enc.conv_graph(topo, lvl)
        c = layer.out_channels
        out = F.linear(x, layer.weight, layer.bias)  # one linear map: centre + S supports
        return out[..., :c] + _naive_support_max(
            d, layer.unit_directions(), nbr, layer.supports, out[..., c:]
        )

    def bn_relu(bn, x):
        b, n, c = x.shape
        return F.relu(bn(x.reshape(b * n, c))).view(b, n, c)

    def pool(x, lvl):
        nbr = topo.neighbors[lvl][..., : enc.pool.neighbors]
        pooled = gather_points(x, nbr).max(dim=2)[0]  # max at every point, then keep the sampled ones
        return gather_points(pooled, topo.keep[lvl])

    d0, n0 = enc.conv_graph(topo, 0)
    f0 = _naive_support_max(d0, enc.surface.unit_directions(), n0, enc.surface.supports, None)
    f1 = bn_relu(enc.norms[0], conv(enc.convs[0], 0, f0))
    f2 = bn_relu(enc.norms[1], conv(enc.convs[1], 1, pool(f1, 0)))
    f3 = bn_relu(enc.norms[2], conv(enc.convs[2], 1, f2))
    f4 = conv(enc.convs[3], 2, pool(f3, 1))
    if enc.final_bn_relu:
        f4 = bn_relu(enc.norms[3], f4)
    return PointFeatures([f0, f1, f2, f3, f4], list(enc.levels), topo.points, topo.up_index, f4.max(dim=1)[0])


def straightforward_forward(
    model: FSNet,
    points: Tensor,
    category: Tensor,
    object_mask: Tensor | None = None,
    generator: torch.Generator | None = None,
) -> dict[str, Tensor]:
    """Same outputs as ``model(points, category, object_mask, generator)``, computed the straightforward way.

    Random choices are drawn in the same order as :meth:`FSNet.forward`, so equal generator states give
    equal choices.
    """
    model.check_inputs(points, category, object_mask)
    b, n, _ = points.shape
    one_hot = F.one_hot(category.long(), model.num_categories).to(points.dtype)
    if isinstance(model.encoder, GCN3DEncoder):
        feats = _naive_encode(model.encoder, model.encoder.topology(points, generator))
    else:
        feats = model.encoder(points, generator)  # the PointNet encoder has nothing to restructure
    dense = feats.dense()  # (B, N, sum of widths): every layer upsampled to every point
    glob = feats.global_feature.unsqueeze(1).expand(b, n, -1)
    seg_logits, recon = model.seg_head.forward_dense(
        torch.cat([dense, glob, one_hot.unsqueeze(1).expand(b, n, -1)], -1)
    )
    mask = object_mask if object_mask is not None else predicted_object_mask(seg_logits, model.seg_threshold)
    head = head_points(points, mask, model.num_head_points, model.training, generator)
    x = torch.cat([gather_points(dense, head.index), one_hot.unsqueeze(1).expand(b, head.index.shape[1], -1)], -1)
    out = {"seg_logits": seg_logits, "recon": recon}
    out.update(model.rotation_head.forward_dense(x, head.centred))
    out.update(residual_outputs(model.residual, head, one_hot))
    out.update(head_index=head.index, head_mask=head.mask, global_feature=feats.global_feature)
    return out


# ----------------------------------------------------------------------------------------- benchmark


def _inputs(batch: int, num_points: int, seed: int) -> tuple[Tensor, Tensor, Tensor]:
    g = torch.Generator().manual_seed(seed)
    centre = torch.tensor([0.0, 0.0, 0.8])
    points = torch.randn(batch, num_points, 3, generator=g) * 0.06 + centre  # a ~12 cm crop at 80 cm
    category = torch.randint(0, 6, (batch,), generator=g)
    mask = torch.rand(batch, num_points, generator=g) < 0.6
    return points, category, mask


def _loss(out: dict[str, Tensor]) -> Tensor:
    """A stand-in loss touching every output the training step uses."""
    terms = [out[k].pow(2).mean() for k in ("seg_logits", "recon", "t_residual", "size_residual")]
    terms += [out[k].pow(2).mean() for k in ("green", "red", "corners") if k in out and out[k].requires_grad]
    return sum(terms)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--quick", action="store_true", help="short run: fewer repeats, smaller baseline step"
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--points", type=int, default=1028)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=None, help="timing repeats (median is reported)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    reps = args.repeats or (2 if args.quick else 5)
    base_batch = 8 if args.quick else args.batch  # the baseline step needs several GB at batch 32

    rate = matmul_rate(repeats=reps + 2)
    model = FSNet()
    torch_ops = FSNet(kernel_backend="torch")
    torch_ops.load_state_dict(model.state_dict())
    kernel_error = native_kernel_error()
    print(f"native 3DGC kernel: {'built' if kernel_error is None else 'NOT available: ' + kernel_error}")
    print(f"threads {args.threads}, points {args.points}, parameters {count_parameters(model) / 1e6:.3f} M")
    print(f"fp32 matmul rate: {rate:.0f} GFLOP/s (2048^3 GEMM, median)")

    # Same maths check (eval mode, one object batch).
    model.eval(), torch_ops.eval()
    pts, cat, mask = _inputs(4, args.points, 1)
    with torch.no_grad():
        fast, chunked, ref = model(pts, cat), torch_ops(pts, cat), straightforward_forward(model, pts, cat)
    for name, other in (("straightforward", ref), ("fast (torch ops)", chunked)):
        diff = max(
            (fast[k] - other[k]).abs().max().item() for k in ("seg_logits", "recon", "green", "red", "t_residual")
        )
        print(f"max |fast - {name}| over outputs: {diff:.2e}")

    # FLOPs per object (forward, eval), counted on the torch-ops runs (see the module docstring).
    pts1, cat1, _ = _inputs(1, args.points, 2)
    with torch.no_grad():
        flops_seen = count_flops(lambda: model(pts1, cat1))  # the products outside the native kernels
        flops_fast = count_flops(lambda: torch_ops(pts1, cat1))
        flops_ref = count_flops(lambda: straightforward_forward(torch_ops, pts1, cat1))
    print(
        f"forward FLOPs per object (matrix products): fast {flops_fast / 1e9:.2f} G (of which "
        f"{flops_seen / 1e9:.2f} G outside the native kernels), straightforward {flops_ref / 1e9:.2f} G"
    )

    results = {}
    implied = flops_fast / (rate * 1e9)
    with torch.no_grad():
        for batch in (1, args.batch):
            pts, cat, _ = _inputs(batch, args.points, 3)
            for name, fn in (
                ("fast", model),
                ("fast (torch ops)", torch_ops),
                ("straightforward", lambda p, c: straightforward_forward(model, p, c)),
            ):
                med, best = (t / batch for t in time_call(lambda fn=fn, p=pts, c=cat: fn(p, c), reps))
                results[(name, batch)] = med
                flops = flops_ref if name == "straightforward" else flops_fast
                print(
                    f"forward batch {batch:2d} {name:16s}: {med * 1e3:7.1f} ms/object "
                    f"(min {best * 1e3:6.1f}), "
                    f"{flops / med / 1e9:4.0f} GFLOP/s = {flops / med / 1e9 / rate:4.0%} of the matmul rate, "
                    f"{med / implied:5.2f}x the time the fast FLOP count implies"
                )

    model.train(), torch_ops.train()
    steps = {}
    for name, batch in (("fast", args.batch), ("fast (torch ops)", args.batch), ("straightforward", base_batch)):
        pts, cat, mask = _inputs(batch, args.points, 4)
        net = torch_ops if name == "fast (torch ops)" else model
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        fwd = net if name != "straightforward" else (lambda p, c, m: straightforward_forward(model, p, c, m))

        def step(fwd=fwd, pts=pts, cat=cat, mask=mask, opt=opt):
            opt.zero_grad(set_to_none=True)
            _loss(fwd(pts, cat, mask)).backward()
            opt.step()

        train_flops = count_flops(step)
        med, best = time_call(step, max(1, reps - 1) if name == "straightforward" else reps)
        steps[name] = (med, batch)
        print(
            f"train step batch {batch:2d} {name:16s}: {med:6.2f} s (min {best:6.2f}; "
            f"{med / batch * 1e3:6.1f} ms/object), "
            f"{train_flops / batch / 1e9:5.1f} GFLOP/object, {train_flops / med / 1e9:4.0f} GFLOP/s = "
            f"{train_flops / med / 1e9 / rate:4.0%} of the matmul rate"
        )

    # Same fast forward once glibc keeps freed memory (fsnet-train's default, fsnet.utils.allocator): the
    # batch-32 activations are larger than malloc's mmap threshold and page-fault afresh on every call. The
    # deployment form (FSNet.fused_for_inference: head BatchNorms folded once) drops the per-call fold.
    # Each forward is paired with a GEMM-rate measurement just before it (time_against_matmul).
    applied = retain_freed_memory()
    model.eval()
    deployed = model.fused_for_inference()
    retained = {}
    with torch.no_grad():
        for batch in (1, args.batch):
            pts, cat, _ = _inputs(batch, args.points, 3)
            for name, net in (("fast", model), ("deployment form", deployed)):
                fwd = lambda net=net, p=pts, c=cat: net(p, c)  # noqa: E731
                paired = time_against_matmul(fwd, flops_fast * batch, 2 * reps + 1, warmup=2)
                retained[(name, batch)] = paired
                print(
                    f"forward batch {batch:2d} {name}, retained heap{'' if applied else ' (NOT applied)'}: "
                    f"{paired.median / batch * 1e3:7.1f} ms/object (min {paired.best / batch * 1e3:6.1f}), "
                    f"{paired.median_ratio:5.2f}x the implied time at the rate measured next to it "
                    f"(min {paired.best_ratio:4.2f})"
                )
            # Where the rest of the gap is: the matrix products alone, against their own FLOPs.
            rate_now = matmul_rate(repeats=3)
            products = matmul_seconds(lambda p=pts, c=cat: deployed(p, c)) / batch
            print(
                f"forward batch {batch:2d} deployment form: matrix products {products * 1e3:6.1f} ms/object = "
                f"{products / (flops_seen / (rate_now * 1e9)):4.2f}x the time their {flops_seen / 1e9:.2f} "
                f"GFLOP imply at {rate_now:.0f} GFLOP/s; everything else "
                f"{(retained[('deployment form', batch)].median / batch - products) * 1e3:5.1f} ms/object"
            )
    # The machine's matmul rate drifts (190-290 GFLOP/s seen): measure it again and judge every ratio by
    # the faster of the two measurements, which can only make the ratios worse.
    rate_end = matmul_rate(repeats=reps + 2)
    print(f"fp32 matmul rate again at the end: {rate_end:.0f} GFLOP/s")
    if rate_end > rate:
        scale = rate_end / rate
        rate, implied = rate_end, implied / scale
        print(f"ratios below use {rate:.0f} GFLOP/s (those above used the first measurement: x{scale:.2f})")

    fwd_ratio = results[("straightforward", 1)] / results[("fast", 1)]
    fwd_big = results[("straightforward", args.batch)] / results[("fast", args.batch)]
    kernel_gain = results[("fast (torch ops)", args.batch)] / results[("fast", args.batch)]
    step_gain = steps["fast (torch ops)"][0] / steps["fast"][0]
    print(
        f"native kernel vs torch ops: forward {kernel_gain:.1f}x, training step {step_gain:.1f}x "
        f"(batch {args.batch})"
    )
    t_fast, b_fast = steps["fast"]
    t_ref, b_ref = steps["straightforward"]
    step_ratio = (t_ref / b_ref) / (t_fast / b_fast)
    print(f"speed-up forward: {fwd_ratio:.1f}x at batch 1, {fwd_big:.1f}x at batch {args.batch}")
    scaled = f" (scaled from batch {b_ref})" if b_ref != b_fast else ""
    print(
        f"HEADLINE: training step at batch {b_fast}: {t_fast:.2f} s fast vs "
        f"{t_ref * b_fast / b_ref:.2f} s straightforward{scaled} = {step_ratio:.1f}x faster; forward "
        f"{results[('fast', 1)] * 1e3:.1f} ms/object at batch 1 = {results[('fast', 1)] / implied:.2f}x the "
        f"{implied * 1e3:.1f} ms its {flops_fast / 1e9:.2f} GFLOP imply at {rate:.0f} GFLOP/s "
        f"({args.threads} threads, medians); deployment form with the retained heap, paired with the GEMM "
        f"rate: {retained[('deployment form', 1)].median_ratio:.2f}x at batch 1, "
        f"{retained[('deployment form', args.batch)].median_ratio:.2f}x at batch {args.batch} (target 1.5x)"
    )

if __name__ == "__main__":
    main()
