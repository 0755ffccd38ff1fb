r"""A cost model of one forward pass: arithmetic, weight reads and per-operation overhead.

Each aten operation of a pass costs the slower of its arithmetic and its weight reads, plus a fixed
overhead for being an operation at all (dispatch, allocation), and each ``nn.Module`` call a fixed
Python overhead of its own:

$$ t_\text{pass} = \sum_{o \in \text{ops}} \max\!\Big(\frac{F_o}{P}, \frac{W_o}{B}\Big)
   + N_\text{ops}\,c_\text{op} + N_\text{modules}\,c_\text{module} $$

with $F_o$ the operation's floating-point operations, $W_o$ the bytes of the parameters it reads,
$P$ the FLOP rate and $B$ the memory bandwidth. A matrix product with few rows (a pass over 32
tokens has 32) runs well below the peak rate, so $P = P(m_o)$ depends on the operation's row count
$m_o$, interpolated in $\log m$ between measured points. The constants are measured by
micro-benchmarks (``measure_host``): products of m x 1024 by 1024 x 1024 matrices for $P(m)$ (m from 1
to 1024), a matrix-vector product over a matrix larger
than the caches for $B$ (what a one-token pass does to its weights), a loop of small functional
operations for $c_\text{op}$, and a stack of tiny layers for $c_\text{module}$ (its time less its
operations' share). The module term is the fourth constant beyond the plain roofline-plus-dispatch
model: at the course's size about a third of a pass is Python module calls. ``profile`` counts
$F_o$, $W_o$, the operations and the module calls of any callable by running it once under a
``TorchDispatchMode``. At the course's size a pass is almost all overhead, so seven ReMask passes over 32 tokens cost about seven one-token
passes; at the paper's size a one-token pass is bound by $W/B$ and a 32-token pass costs about
what one token costs, the regime of the paper's speed argument (Sec. "Training and Inference").

``GPU_SPECS`` holds a GPU's constants from its data sheet (not measured here) to predict that regime.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

from tsmask_lite.experiments.timing import median_ms


@dataclass(frozen=True)
class HostConstants:
    """The three constants of the cost model for one thread count."""

    flop_rate: tuple[tuple[int, float], ...]   # (rows m, FLOP/s) of m x 1024 by 1024 x 1024 float32 products
    bandwidth: float           # bytes/s of weight reads (a matrix-vector product over a large matrix)
    op_overhead_s: float       # seconds per aten operation on tiny tensors
    module_overhead_s: float   # seconds per nn.Module call beyond its operations
    threads: int

    def to_dict(self) -> dict:
        """Plain dict."""
        return asdict(self)

    def rate(self, rows: float) -> float:
        """FLOP/s of a product with ``rows`` rows: linear in log(rows) between the measured points."""
        points = self.flop_rate
        if rows <= points[0][0]:
            return points[0][1]
        for (m0, r0), (m1, r1) in zip(points, points[1:]):
            if rows <= m1:
                return r0 + (r1 - r0) * math.log(rows / m0) / math.log(m1 / m0)
        return points[-1][1]


@dataclass
class PassProfile:
    """What ``profile`` counted for one call: total FLOPs, parameter bytes read, operations, module
    calls, and each operation's (FLOPs, weight bytes, rows) for the per-operation maximum."""

    flops: float
    weight_bytes: float
    ops: int
    module_calls: int
    per_op: list[tuple[float, float, float]]

    def predict_s(self, host: HostConstants) -> float:
        """Predicted seconds on ``host`` (the module docstring's equation)."""
        return (sum(max(f / host.rate(m) if f else 0.0, b / host.bandwidth) for f, b, m in self.per_op)
                + self.ops * host.op_overhead_s + self.module_calls * host.module_overhead_s)

    def summary(self) -> dict:
        """The totals, JSON-ready."""
        return {"flops": self.flops, "weight_bytes": self.weight_bytes, "ops": self.ops,
                "module_calls": self.module_calls}


def _attention_flops(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> float:
    """2 * B * H * Lq * Lk * (E + Ev): the two products of scaled dot-product attention."""
    *batch, lq, e = q.shape
    return 2.0 * math.prod(batch) * lq * k.shape[-2] * (e + v.shape[-1])


def _flops(func, args: tuple, kwargs: dict, out) -> tuple[float, float]:
    """FLOPs and row count of one aten operation: torch's formulas where it has one (mm, addmm, bmm,
    convolution), and the composite operations that inference mode keeps whole (linear, conv2d,
    matmul, scaled dot-product attention, the fused transformer encoder layer); (0, 0) for
    element-wise work."""
    packet = func._overloadpacket
    name = packet.__name__
    if name in ("linear", "matmul"):
        rows = out.numel() / out.shape[-1]
        return 2.0 * rows * out.shape[-1] * args[0].shape[-1], rows
    if name in ("conv2d", "convolution", "_convolution"):
        w = args[1]
        rows = out.numel() / out.shape[1]
        return 2.0 * out.numel() * w[0].numel(), rows
    if "scaled_dot_product" in name:
        q = args[0]
        return _attention_flops(*args[:3]), q.numel() / q.shape[-1]
    if name == "_transformer_encoder_layer_fwd":
        src, embed_dim = args[0], args[1]
        weights = (args[3], args[5], args[14], args[16])       # qkv, output projection, the FFN's two
        tokens = src.numel() / embed_dim
        return (2.0 * tokens * sum(w.numel() for w in weights) + 4.0 * tokens * src.shape[-2] * embed_dim, tokens)
    if packet in flop_registry:                                 # mm, addmm, bmm, baddbmm
        return float(flop_registry[packet](*args, **kwargs, out_val=out)), out.numel() / out.shape[-1]
    return 0.0, 0.0


class _Counter(TorchDispatchMode):
    """Counts every aten operation, its FLOPs and the bytes of the parameters among its inputs (an
    embedding lookup reads only the rows it returns)."""

    def __init__(self, parameter_storages: set[int]) -> None:
        super().__init__()
        self.parameter_storages = parameter_storages
        self.per_op: list[tuple[float, float, float]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        flops, rows = _flops(func, args, kwargs, out)
        seen, weight = set(), 0.0
        for a in (*args, *kwargs.values()):
            if isinstance(a, torch.Tensor) and a.untyped_storage().data_ptr() in self.parameter_storages:
                key = (a.data_ptr(), a.shape)
                if key not in seen:
                    seen.add(key)
                    weight += a.numel() * a.element_size()
        if func._overloadpacket.__name__ == "embedding":
            weight = out.numel() * out.element_size()
        self.per_op.append((flops, weight, rows))
        return out


def profile(fn: Callable[[], object], modules: list[nn.Module]) -> PassProfile:
    """Run ``fn`` once (in inference mode, as it is timed) and count its operations and module calls;
    a tensor counts as a weight read when it is a parameter or buffer of one of ``modules`` (each read
    once per operation)."""
    storages = {t.untyped_storage().data_ptr() for m in modules for t in (*m.parameters(), *m.buffers())}
    counter = _Counter(storages)
    calls = [0]

    def count_call(module: nn.Module, inputs: tuple) -> None:
        calls[0] += 1

    hook = nn.modules.module.register_module_forward_pre_hook(count_call)
    try:
        with torch.inference_mode(), counter:
            fn()
    finally:
        hook.remove()
    per_op = counter.per_op
    return PassProfile(sum(o[0] for o in per_op), sum(o[1] for o in per_op), len(per_op), calls[0], per_op)


def _tiny_layers(width: int = 16, depth: int = 32) -> nn.Module:
    return nn.Sequential(*[nn.Sequential(nn.Linear(width, width), nn.LayerNorm(width), nn.GELU())
                           for _ in range(depth)]).eval()


def measure_host(threads: int, repeats: int = 20, rows_measured: tuple[int, ...] = (1, 4, 16, 32, 64, 256, 1024),
                 bandwidth_shape: tuple[int, int] = (8192, 4096)) -> HostConstants:
    """Measure the four constants on this machine at ``threads`` threads (medians over ``repeats``).

    ``bandwidth_shape``: the float32 matrix read by the matrix-vector product (128 MiB by default,
    larger than any CPU cache, so it is read from memory each time)."""
    g = torch.Generator().manual_seed(0)
    b = torch.randn(1024, 1024, generator=g)
    rates = []
    for rows in rows_measured:
        a = torch.randn(rows, 1024, generator=g)
        ms = median_ms(lambda a=a: nn.functional.linear(a, b), repeats, 3, threads)["median"]
        rates.append((rows, 2.0 * rows * 1024 * 1024 / (ms / 1e3)))
    w = torch.randn(*bandwidth_shape, generator=g)
    v = torch.randn(bandwidth_shape[1], generator=g)
    matvec_ms = median_ms(lambda: w @ v, repeats, 3, threads)["median"]
    x, small_w, small_b = torch.randn(1, 16, generator=g), torch.randn(16, 16, generator=g), torch.randn(16, generator=g)

    def small_ops() -> None:           # the kinds of operation a pass is made of, on tiny tensors
        with torch.inference_mode():
            y = x
            for _ in range(32):
                y = nn.functional.linear(y, small_w, small_b)
                y = nn.functional.gelu(nn.functional.layer_norm(y, (16,), small_b, small_b))
                y = (y + x).view(1, 16)

    tiny = _tiny_layers()

    def tiny_layers() -> None:
        with torch.inference_mode():
            tiny(x)

    op_s = median_ms(small_ops, repeats, 3, threads)["median"] / 1e3 / profile(small_ops, []).ops
    layers = profile(tiny_layers, [tiny])
    layers_s = median_ms(tiny_layers, repeats, 3, threads)["median"] / 1e3
    return HostConstants(flop_rate=tuple(rates),
                         bandwidth=w.numel() * w.element_size() / (matvec_ms / 1e3), op_overhead_s=op_s,
                         module_overhead_s=max(0.0, layers_s - layers.ops * op_s) / layers.module_calls,
                         threads=threads)


# A GPU's data-sheet constants (not measured here): float32 without tensor cores (PyTorch's default
# for float32 matrix products) at every row count and HBM3 bandwidth, with an assumed eager-PyTorch cost of 6 us per
# operation (dispatch and kernel launch). The Python around the modules runs on the host whatever the
# device, so a prediction takes the measured host's module overhead (``gpu_constants``).
GPU_SPECS = {"nvidia-h100-sxm": {"flop_rate": ((1, 67e12),), "bandwidth": 3.35e12, "op_overhead_s": 6e-6}}


def gpu_constants(name: str, host: HostConstants) -> HostConstants:
    """The cost model's constants for GPU ``name`` of ``GPU_SPECS`` driven from ``host``."""
    return HostConstants(**GPU_SPECS[name], module_overhead_s=host.module_overhead_s, threads=0)
