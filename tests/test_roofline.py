"""benchmarks/_roofline.py: the per-op FLOP and byte counts behind ``benchmarks/train.py --roofline``."""

import importlib.util
import pathlib
import sys

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

_BENCHMARKS = pathlib.Path(__file__).resolve().parent.parent / "benchmarks"
sys.path.insert(0, str(_BENCHMARKS))  # _roofline imports its sibling _timing, as benchmarks/train.py runs it
_PATH = _BENCHMARKS / "_roofline.py"
_spec = importlib.util.spec_from_file_location("_roofline", _PATH)
roofline = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(roofline)


def test_bytes_are_each_read_and_write_once_and_views_move_nothing():
    a, b = torch.randn(300, 200), torch.randn(300, 200)
    mode = roofline.record_ops(lambda: (a + b).t().reshape(-1)[:10].mul_(2.0))
    names = [name for name, _, _ in mode.ops]
    # t and slicing are views; reshaping the transpose copies it once (clone), then aliases the copy (_unsafe_view)
    assert names == ["aten.add", "aten.clone", "aten.mul_"], names
    assert mode.ops[1][2] == 2 * 300 * 200 * 4
    add = next(op for op in mode.ops if op[0] == "aten.add")
    assert add[2] == 3 * 300 * 200 * 4  # two inputs read, one output written
    mul = next(op for op in mode.ops if op[0] == "aten.mul_")
    assert mul[2] == 2 * 10 * 4  # the 10-element slice, read and written in place


def test_expanded_arguments_count_their_storage_not_their_broadcast_size():
    x = torch.randn(1000, 64)
    bias = torch.randn(64)
    mode = roofline.record_ops(lambda: x + bias.expand(1000, 64))
    (name, flops, nbytes), = [op for op in mode.ops if op[0] == "aten.add"]
    assert nbytes == (1000 * 64 + 64 + 1000 * 64) * 4 and flops == 0


def test_flops_match_flop_counter_mode_through_forward_and_backward():
    torch.manual_seed(0)
    conv = torch.nn.Conv2d(3, 8, 4, stride=2)
    lin = torch.nn.Linear(8 * 15 * 15, 5)
    x = torch.randn(6, 3, 32, 32)

    def update():
        lin(torch.nn.functional.elu(conv(x)).flatten(1)).square().sum().backward()

    with FlopCounterMode(display=False) as counter:
        update()
    mode = roofline.record_ops(update)
    assert sum(f for _, f, _ in mode.ops) == counter.get_total_flops() > 0
    assert any(name == "aten.convolution_backward" for name, _, _ in mode.ops)


def test_summary_charges_large_ops_at_the_streaming_rate_and_small_ones_their_flops():
    mode = roofline.RooflineMode()
    mode.ops = [("aten.mm", 2_000_000, 4_000), ("aten.add", 0, 8 << 20), ("aten.mul", 0, 1 << 10)]
    curve = [(2 << 20, 40e9), (8 << 20, 20e9), (128 << 20, 10e9)]
    s = mode.summary(rate_flops=1e11, bandwidth=curve, op_overhead_s=1e-6, cache_bytes=1 << 20)
    assert s["ops"] == 3 and s["bytes"] == 4_000 + (8 << 20) + 1024 and s["dram_bytes"] == 8 << 20
    assert s["compute_s"] == pytest.approx(2e-5)
    # mm: its FLOPs (its bytes are cache-sized); add: 8 MiB at the 8 MiB probe's 20 GB/s; mul: cache-sized, no FLOPs
    assert s["roofline_s"] == pytest.approx(2e-5 + (8 << 20) / 20e9)
    assert s["overhead_s"] == pytest.approx(3e-6)
    assert list(s["memory_bound_s"]) == ["aten.add"]


@pytest.mark.parametrize("nbytes, want", [(1 << 20, 40e9), (2 << 20, 40e9), (100 << 20, 20e9), (1 << 30, 10e9)])
def test_bandwidth_at_takes_the_largest_probe_not_above_the_op(nbytes, want):
    curve = [(2 << 20, 40e9), (8 << 20, 20e9), (128 << 20, 10e9)]
    assert roofline.bandwidth_at(curve, nbytes) == want


def test_measured_rates_are_positive_and_the_op_overhead_is_microseconds():
    curve = roofline.memory_bandwidth_curve(probe_bytes=(1 << 20, 16 << 20), seconds=0.05)
    assert [size for size, _ in curve] == [1 << 20, 16 << 20]
    assert all(1e8 < rate < 1e13 for _, rate in curve), curve
    assert 1e-8 < roofline.op_overhead_s(chain=20, repeats=3) < 1e-3


def test_measured_op_seconds_counts_outermost_recorded_ops_once():
    a = torch.randn(256, 256)
    lin = torch.nn.Linear(256, 256)

    def fn():
        lin(a.double().float())  # _to_copy calls copy_ inside; linear (composite) calls addmm

    names = {name for name, _, _ in roofline.record_ops(fn).ops}
    assert {"aten._to_copy", "aten.addmm"} <= names and "aten.linear" not in names
    measured, wall_s = roofline.measured_op_seconds(fn, names | {"aten.copy_"}, repeats=2)
    assert set(measured) <= names  # copy_ runs only inside _to_copy, so it is never outermost
    assert measured["aten.addmm"] > 0 and measured["aten._to_copy"] > 0
    assert sum(measured.values()) <= wall_s
