"""An unfused-eager roofline for one update: every aten op's FLOPs *and* bytes, against this machine's rates.

The issue's floor (FLOPs / the 2048^2 matmul rate) assumes every FLOP runs at the rate of a large matmul. Ops that
move more bytes than they compute on (elementwise ops, normalisation, small-channel convs, the optimiser) are bound
by memory bandwidth instead, and every eager op also pays a fixed dispatch cost. ``RooflineMode`` watches every aten
op an update dispatches (forward, backward and the optimiser step: everything that reaches the dispatcher) and
records, per op:

* its FLOPs, by ``torch.utils.flop_counter``'s formulas (the same counts as ``FlopCounterMode``: matmuls and convs);
* the bytes it must move at least: every tensor it reads and every tensor it writes, once each. View ops (which
  move nothing) and uninitialised allocations are skipped; an expanded (stride-0) argument counts its storage, not
  its broadcast size. What an op moves internally (oneDNN's weight reorders, im2col buffers, re-reads of
  a tensor that does not fit in cache) is not seen, so the bytes are a lower bound for unfused eager execution;
  fusion (torch.compile) can move fewer.

``roofline_s`` sums ``max(flops / matmul rate, bytes / streaming rate)`` over the ops that move more than
``cache_bytes`` (a core's L2: their data cannot stay in it between ops), with the streaming rate measured on this
machine at the op's working-set size (L3 for a few MiB, DRAM beyond it), and ``flops / matmul rate`` over the
smaller ones, whose bytes mostly come from L1/L2. ``overhead_s`` is the op count times the measured cost of one tiny
eager op under autograd (``op_overhead_s``). Their sum is a floor for this exact sequence of eager ops on this machine, next to which the
FLOP floor's gap can be read as compute, memory or dispatch.
"""

from __future__ import annotations

import statistics
import time
from collections import defaultdict
from typing import Callable

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten
from torch.utils.flop_counter import flop_registry

from _timing import median_seconds

# Ops that move no data although their schemas are not views: allocations whose output is uninitialised memory, and
# reshapes that alias their (fresh) input.
_NO_DATA = {torch.ops.aten.empty.memory_format, torch.ops.aten.empty_strided.default, torch.ops.aten.empty_like.default,
            torch.ops.aten.new_empty.default, torch.ops.aten.new_empty_strided.default,
            torch.ops.aten._unsafe_view.default, torch.ops.aten.lift_fresh.default}


def tensor_bytes(t: torch.Tensor) -> int:
    """Bytes an op must touch to read or write ``t`` once: its elements, or its storage if that is smaller
    (broadcast views); 0 for a meta tensor."""
    if t.device.type == "meta":
        return 0
    return min(t.numel() * t.element_size(), t.untyped_storage().nbytes())


class RooflineMode(TorchDispatchMode):
    """Record every dispatched aten op's FLOPs and minimal bytes (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__()
        self.ops: list[tuple[str, int, int]] = []  # (op name, flops, bytes)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        if func.is_view or func in _NO_DATA:
            return out
        packet = func._overloadpacket
        flops = int(flop_registry[packet](*args, **kwargs, out_val=out)) if packet in flop_registry else 0
        inputs = [t for t in tree_flatten((args, kwargs))[0] if isinstance(t, torch.Tensor)]
        outputs = [t for t in tree_flatten(out)[0] if isinstance(t, torch.Tensor)]
        self.ops.append((str(packet), flops, sum(map(tensor_bytes, inputs)) + sum(map(tensor_bytes, outputs))))
        return out

    def summary(self, rate_flops: float, bandwidth: list[tuple[int, float]], op_overhead_s: float,
                cache_bytes: int) -> dict:
        """Totals and the floors (seconds) at the given matmul rate, streaming rates by size
        (``memory_bandwidth_curve``) and per-op dispatch cost; ops moving at most ``cache_bytes`` are charged
        their FLOPs only."""
        compute_s = sum(f for _, f, _ in self.ops) / rate_flops
        roofline_s = 0.0
        memory_bound_s: dict[str, float] = defaultdict(float)  # op name -> seconds its bytes cost above its FLOPs
        by_name_s: dict[str, float] = defaultdict(float)  # op name -> its roofline seconds
        for name, f, b in self.ops:
            f_s = f / rate_flops
            b_s = b / bandwidth_at(bandwidth, b) if b > cache_bytes else 0.0
            roofline_s += max(f_s, b_s)
            by_name_s[name] += max(f_s, b_s)
            if b_s > f_s:
                memory_bound_s[name] += b_s - f_s
        return {"ops": len(self.ops), "flops": sum(f for _, f, _ in self.ops),
                "bytes": sum(b for _, _, b in self.ops),
                "dram_bytes": sum(b for _, _, b in self.ops if b > cache_bytes),
                "compute_s": compute_s, "roofline_s": roofline_s, "overhead_s": len(self.ops) * op_overhead_s,
                "memory_bound_s": dict(sorted(memory_bound_s.items(), key=lambda kv: -kv[1])),
                "roofline_by_name_s": dict(by_name_s)}


def record_ops(fn: Callable[[], object]) -> RooflineMode:
    """Run ``fn`` once under a ``RooflineMode`` and return the mode with its ops."""
    with RooflineMode() as mode:
        fn()
    return mode


def measured_op_seconds(fn: Callable[[], object], names: set[str], repeats: int = 3,
                        ) -> tuple[dict[str, float], float]:
    """Mean seconds per call of ``fn`` spent in each op of ``names`` (``RooflineMode``'s names, e.g.
    ``aten.convolution_backward``), measured by ``torch.profiler`` over ``repeats`` calls, and the mean wall seconds
    of a profiled call. An op's time is its profiler event's inclusive CPU time where no enclosing event is also
    one of ``names`` (so ``aten._to_copy``'s inner ``aten.copy_`` is not counted twice, while ``aten.addmm``
    under the composite ``aten.linear``, which dispatch never shows, is). The profiler adds a few microseconds per
    op, so small ops read high."""
    from torch.profiler import ProfilerActivity, profile

    seconds: dict[str, float] = defaultdict(float)
    wall_s = 0.0
    for _ in range(repeats):
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            t = time.perf_counter()
            fn()
            wall_s += time.perf_counter() - t
        for event in prof.events():
            name = event.name.replace("::", ".")
            if name not in names:
                continue
            parent = event.cpu_parent
            while parent is not None and parent.name.replace("::", ".") not in names:
                parent = parent.cpu_parent
            if parent is None:
                seconds[name] += event.cpu_time_total * 1e-6 / repeats
    return dict(seconds), wall_s / repeats


BANDWIDTH_PROBE_BYTES = (2 << 20, 8 << 20, 32 << 20, 128 << 20, 768 << 20)


def memory_bandwidth_curve(probe_bytes: tuple[int, ...] = BANDWIDTH_PROBE_BYTES,
                           seconds: float = 0.5) -> list[tuple[int, float]]:
    """This machine's streaming rate (bytes/s) by working-set size: for each size, the faster of a copy
    (``b.copy_(a)``, 8 bytes per float32) and an add (``torch.add(a, b, out=c)``, 12 bytes per float32) that move
    that many bytes, the median of repeats over about ``seconds``. Small sizes run from the caches (L2, L3), the
    largest from DRAM."""
    curve = []
    for size in probe_bytes:
        rates = []
        for per_float, n_tensors in ((8, 2), (12, 3)):
            n = size // per_float
            ts = [torch.rand(n) for _ in range(n_tensors)]
            fn = (lambda: ts[1].copy_(ts[0])) if n_tensors == 2 else (lambda: torch.add(ts[0], ts[1], out=ts[2]))
            fn()
            times = []
            end = time.perf_counter() + seconds
            while time.perf_counter() < end or len(times) < 3:
                t = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t)
            rates.append(n * per_float / statistics.median(times))
        curve.append((size, max(rates)))
    return curve


def bandwidth_at(curve: list[tuple[int, float]], nbytes: int) -> float:
    """The streaming rate for an op that moves ``nbytes``: the rate measured at the largest probe size that is not
    larger (so that the floor stays a floor: a smaller working set is never charged DRAM's rate), or the smallest
    probe's rate below it."""
    rate = curve[0][1]
    for size, r in curve:
        if size <= nbytes:
            rate = r
    return rate


def op_overhead_s(chain: int = 200, repeats: int = 20) -> float:
    """Seconds one tiny eager op costs under autograd: a chain of ``chain`` multiplications of a 1-element tensor
    that requires grad, forward and backward, timed (median of ``repeats``) and divided by the aten ops it
    dispatches (counted by ``RooflineMode``). Python, the dispatcher, autograd's graph and the kernel launch, with
    no data to move."""
    x0 = torch.ones(1, requires_grad=True)

    def run() -> None:
        x = x0
        for _ in range(chain):
            x = x * 1.0001
        x.sum().backward()

    n_ops = len(record_ops(run).ops)
    return median_seconds((run,), repeats)[0] / n_ops
