r"""A cost model of one forward pass: arithmetic, weight reads, element-wise work and overheads.

Each aten operation of a pass costs the slower of its arithmetic and its weight reads (a product or
a convolution; a product whose weights are still in the cache, its arithmetic at the cache-resident
rate) or its elements' share (element-wise work and reductions), plus a fixed overhead for
being an operation at all (dispatch, allocation); each ``nn.Module`` call adds a fixed Python overhead:

$$ t_\text{pass} = \sum_{o\,\in\,\text{products}} \begin{cases} F_o / P_c(m_o) & d_o \le C \\
   \max\!\big(F_o / P(m_o),\; W_o / B\big) & \text{otherwise} \end{cases}
   + \sum_{o\,\in\,\text{convs}} \max\!\Big(\frac{F_o}{P_\text{conv}(r_o)}, \frac{W_o}{B}\Big)
   + \sum_{o\,\in\,\text{others}} E_o\,c_\text{elem} + \sum_o c_{\text{op}}(o) + N_\text{modules}\,c_\text{module} $$

with $F_o$ the operation's floating-point operations, $W_o$ the bytes of the parameters it reads,
$m_o$ its row count (a pass over 32 tokens has 32: a product with few rows runs well below the
peak rate, so the rate $P(m)$ is interpolated in $\log m$ between measured points), $B$ the
memory bandwidth and $E_o$ the elements an element-wise operation writes (views write none).
$d_o$ is the weights' reuse distance: the bytes of the distinct weights read since the same weights
were last read, their own included (infinite at a first read, zero for a product of activations); at
most the last-level cache's size $C$, they are still in the cache and the product runs at the
cache-resident rate $P_c(m)$ (a decoder that runs 32 one-token passes over weights that fit in the
cache reads them from memory once, not 32 times). Convolutions take their own rate, interpolated in
the log of their output positions $r_o$ (few channels: far below a product's; a batch of maps runs
faster per map than one); an einsum is a product. $c_\text{op}(o)$ is the fixed price of being an
operation: $c_\text{view}$ for a view, $c_\text{op}$ for any other. The constants are measured by
micro-benchmarks (``host_benchmarks``): m x 1024 by 1024 x 1024 products for $P(m)$, m from 1 to
1024, each on the next of a pool of weight matrices larger than the caches (a model's weights come
from memory, not from a cache a repeated product keeps warm), and the same products repeated on one
4 MiB matrix for $P_c(m)$; 16-channel 3 x 3 convolutions of stride 2 on one and on 16 maps of 32 x 32,
the course encoder's shape, for $P_\text{conv}$; a matrix-vector product over a matrix larger than
the caches for $B$ (what a one-token pass does to its weights); GELU, add and softmax over 65,536
numbers for $c_\text{elem}$ (these repeated on inputs in cache, as a pass's activations are); a loop
of linear, layer norm, GELU and add calls on tiny tensors, the kinds a layer is made of, for
$c_\text{op}$, and a loop of views for $c_\text{view}$; and a stack of tiny layers for
$c_\text{module}$ (its time less its operations'). $C$ is read from the operating system
(``last_level_cache_bytes``). The
constants drift while a bench runs, so the scale bench measures them in the same interleaved rounds
as the passes they price. ``profile`` counts all of it for any callable
by running it once under a ``TorchDispatchMode``.

At the course's size a pass is almost all overhead, so a pass over 32 tokens costs about twice a
one-token pass, not 32 times. The paper's speed argument (Sec. "Training and Inference") is that on a
GPU at its size both are bound by $W/B$, so 32 tokens cost what one costs; on a CPU, whose balance is
a few FLOPs per byte, a 32-token pass is compute-bound instead. ``GPU_SPECS`` holds a GPU's constants
from its data sheet (not measured here) to predict that regime, with every weight read from its
memory: there the operations' overheads outweigh the weight reads (notebook 09).
"""

from __future__ import annotations

import itertools
import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import NamedTuple

import torch
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

from tsmask_lite.utils.timing import interleaved_median_ms


@dataclass(frozen=True)
class HostConstants:
    """The constants of the cost model for one thread count (the module docstring's equation)."""

    flop_rate: tuple[tuple[int, float], ...]   # (rows m, FLOP/s) of m x 1024 by 1024 x 1024 float32 products
    #                                            whose weights come from memory
    conv_rate: float           # FLOP/s of a 16-channel 3 x 3, stride-2 convolution of a 32 x 32 map
    bandwidth: float           # bytes/s of weight reads (a matrix-vector product over a large matrix)
    element_s: float           # seconds per element written by element-wise work
    op_overhead_s: float       # seconds per aten operation on tiny tensors
    module_overhead_s: float   # seconds per nn.Module call beyond its operations
    threads: int
    view_overhead_s: float | None = None     # seconds per view (None: op_overhead_s)
    conv_batched_rate: float | None = None   # FLOP/s of the same convolution over CONV_BATCH maps at once
    cached_flop_rate: tuple[tuple[int, float], ...] | None = None   # (rows m, FLOP/s) of the same products
    #                                                                  with their weight matrix in cache
    cache_bytes: float | None = None         # the last-level cache (None: every weight from memory)

    def to_dict(self) -> dict:
        """Plain dict."""
        return asdict(self)

    def overhead(self, kind: str) -> float:
        """Seconds of fixed price for one operation of ``kind`` (a view's, or any other's)."""
        return self.view_overhead_s if kind == "view" and self.view_overhead_s is not None else self.op_overhead_s

    def rate(self, rows: float, cached: bool = False) -> float:
        """FLOP/s of a product with ``rows`` rows, its weights from memory (or, ``cached``, from the
        cache): linear in log(rows) between the measured points."""
        return _interpolate(self.cached_flop_rate if cached and self.cached_flop_rate else self.flop_rate, rows)

    def conv(self, rows: float) -> float:
        """FLOP/s of a convolution writing ``rows`` output positions (batch x height x width): linear
        in log(rows) between the one-map and the CONV_BATCH-map benchmarks."""
        if self.conv_batched_rate is None:
            return self.conv_rate
        return _interpolate(((CONV_ROWS, self.conv_rate), (CONV_BATCH * CONV_ROWS, self.conv_batched_rate)), rows)

    def in_cache(self, reuse_bytes: float) -> bool:
        """Whether weights last read ``reuse_bytes`` of distinct weights ago are still in the cache."""
        return self.cache_bytes is not None and self.cached_flop_rate is not None and reuse_bytes <= self.cache_bytes


def _interpolate(points: tuple[tuple[int, float], ...], rows: float) -> float:
    if rows <= points[0][0]:
        return points[0][1]
    for (m0, r0), (m1, r1) in zip(points, points[1:]):
        if rows <= m1:
            return r0 + (r1 - r0) * math.log(rows / m0) / math.log(m1 / m0)
    return points[-1][1]


class OpCount(NamedTuple):
    """One operation as ``profile`` counted it."""

    kind: str              # "product", "conv", "view" or "other"
    flops: float
    weight_bytes: float
    rows: float
    elements: float        # elements written (element-wise work)
    name: str = ""         # the aten operation (``linear``, ``add``, ...)
    reuse_bytes: float = math.inf   # distinct weight bytes read since this operation's weights were last
    #                                 read, its own included (inf: first read; 0: it reads no weights)


@dataclass
class PassProfile:
    """What ``profile`` counted for one call: total FLOPs, parameter bytes read, operations, module
    calls, and per operation an ``OpCount`` (or a tuple of its fields) for the sum."""

    flops: float
    weight_bytes: float
    ops: int
    module_calls: int
    per_op: list[OpCount]

    def overhead_s(self, host: HostConstants) -> float:
        """The fixed prices alone: every operation's and every module call's."""
        ops = [OpCount(*op) for op in self.per_op]
        return sum(host.overhead(op.kind) for op in ops) + self.module_calls * host.module_overhead_s

    def predict_s(self, host: HostConstants) -> float:
        """Predicted seconds on ``host`` (the module docstring's equation)."""
        work = 0.0
        for op in (OpCount(*op) for op in self.per_op):
            if op.kind == "product" and host.in_cache(op.reuse_bytes):
                work += op.flops / host.rate(op.rows, cached=True)
            elif op.kind == "product":
                work += max(op.flops / host.rate(op.rows), op.weight_bytes / host.bandwidth)
            elif op.kind == "conv":
                work += max(op.flops / host.conv(op.rows), op.weight_bytes / host.bandwidth)
            else:
                work += op.elements * host.element_s
        return work + self.overhead_s(host)

    def summary(self) -> dict:
        """The totals, JSON-ready."""
        return {"flops": self.flops, "weight_bytes": self.weight_bytes, "ops": self.ops,
                "module_calls": self.module_calls}


def _attention_flops(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> float:
    """2 * B * H * Lq * Lk * (E + Ev): the two products of scaled dot-product attention."""
    *batch, lq, e = q.shape
    return 2.0 * math.prod(batch) * lq * k.shape[-2] * (e + v.shape[-1])


def _einsum_flops(equation: str, operands: list[torch.Tensor], out: torch.Tensor) -> float:
    """2 x the output's elements x the sizes of the contracted indices (those not in the output)."""
    inputs, _, output = equation.replace(" ", "").partition("->")
    sizes: dict[str, int] = {}
    for spec, operand in zip(inputs.split(","), operands):
        before, ellipsis, after = spec.partition("...")
        sizes.update(zip(before, operand.shape))
        if ellipsis:
            sizes.update(zip(after, operand.shape[operand.dim() - len(after):]))
    if not output:                                      # implicit output: the indices seen once, sorted
        letters = inputs.replace(",", "").replace(".", "")
        output = "".join(sorted(c for c in set(letters) if letters.count(c) == 1))
    return 2.0 * out.numel() * math.prod(size for index, size in sizes.items() if index not in output)


def _flops(func, args: tuple, kwargs: dict, out) -> tuple[str, float, float]:
    """Kind ("product", "conv" or "other"), FLOPs and row count of one aten operation: torch's
    formulas where it has one (mm, addmm, bmm), and the composite operations that inference mode
    keeps whole (linear, matmul, einsum, conv2d, scaled dot-product attention, the fused transformer
    encoder layer); element-wise work and reductions are "other", with no FLOPs counted."""
    packet = func._overloadpacket
    name = packet.__name__
    if name == "einsum":
        return "product", _einsum_flops(args[0], list(args[1]), out), out.numel() / max(out.shape[-1], 1)
    if name in ("linear", "matmul"):
        rows = out.numel() / out.shape[-1]
        return "product", 2.0 * rows * out.shape[-1] * args[0].shape[-1], rows
    if name in ("conv2d", "convolution", "_convolution"):
        return "conv", 2.0 * out.numel() * args[1][0].numel(), out.numel() / out.shape[1]
    if "scaled_dot_product" in name:
        q = args[0]
        return "product", _attention_flops(*args[:3]), q.numel() / q.shape[-1]
    if name == "_transformer_encoder_layer_fwd":
        src, embed_dim = args[0], args[1]
        weights = (args[3], args[5], args[14], args[16])       # qkv, output projection, the FFN's two
        tokens = src.numel() / embed_dim
        return ("product", 2.0 * tokens * sum(w.numel() for w in weights) + 4.0 * tokens * src.shape[-2] * embed_dim,
                tokens)
    if packet in flop_registry:                                 # mm, addmm, bmm, baddbmm
        return "product", float(flop_registry[packet](*args, **kwargs, out_val=out)), out.numel() / out.shape[-1]
    return "other", 0.0, 0.0


def _is_view(func) -> bool:
    """True for an operation that returns an alias of its input without writing it (view, permute, ...)."""
    returns = func._schema.returns
    return bool(returns) and returns[0].alias_info is not None and not returns[0].alias_info.is_write


class _Counter(TorchDispatchMode):
    """Counts every aten operation, its FLOPs and the bytes of the parameters among its inputs (an
    embedding lookup reads only the rows it returns), and for each its weights' reuse distance: the
    bytes of the distinct weights read since they were last read (a least-recently-used stack)."""

    def __init__(self, parameter_storages: set[int]) -> None:
        super().__init__()
        self.parameter_storages = parameter_storages
        self.per_op: list[OpCount] = []
        self.recent: OrderedDict[tuple, float] = OrderedDict()     # weight -> bytes, least recent first

    def _reuse_bytes(self, weights: dict[tuple, float]) -> float:
        if not weights:
            return 0.0
        reuse = 0.0
        for key in weights:
            if key not in self.recent:
                reuse = math.inf
                continue
            since = 0.0
            for other in reversed(self.recent):
                if other == key:
                    break
                since += self.recent[other]
            reuse = max(reuse, since + self.recent[key])
        for key, size in weights.items():
            self.recent[key] = size
            self.recent.move_to_end(key)
        return reuse

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        kind, flops, rows = _flops(func, args, kwargs, out)
        weights: dict[tuple, float] = {}
        for a in (*args, *kwargs.values()):
            if isinstance(a, torch.Tensor) and a.untyped_storage().data_ptr() in self.parameter_storages:
                weights.setdefault((a.data_ptr(), a.shape), float(a.numel() * a.element_size()))
        if func._overloadpacket.__name__ == "embedding":
            weights = {key: float(out.numel() * out.element_size()) for key in weights}
        elements = 0.0
        if kind == "other" and _is_view(func):
            kind = "view"
        elif kind == "other" and isinstance(out, torch.Tensor):
            elements = float(out.numel())
        self.per_op.append(OpCount(kind, flops, sum(weights.values()), rows, elements, func._overloadpacket.__name__,
                                   self._reuse_bytes(weights)))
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
    return PassProfile(sum(o[1] for o in per_op), sum(o[2] for o in per_op), len(per_op), calls[0], per_op)


def _tiny_layers(width: int = 16, depth: int = 32) -> nn.Module:
    return nn.Sequential(*[nn.Sequential(nn.Linear(width, width), nn.LayerNorm(width), nn.GELU())
                           for _ in range(depth)]).eval()


ROWS_MEASURED = (1, 4, 16, 32, 64, 256, 1024)
TINY_STEPS = 32
WARM_REPEATS = 8      # a convolution, element-wise work and a cached product run on inputs in cache
CONV_ROWS = 16 * 16   # output positions of the benchmark convolution over one 32 x 32 map
CONV_BATCH = 16       # maps in the batched convolution benchmark


def last_level_cache_bytes() -> int | None:
    """The size of this CPU's largest cache, from Linux's sysfs (None where it cannot be read)."""
    sizes, units = [], {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}
    for path in Path("/sys/devices/system/cpu/cpu0/cache").glob("index*/size"):
        text = path.read_text().strip()
        try:
            sizes.append(int(text[:-1]) * units[text[-1]] if text[-1] in units else int(text))
        except ValueError:
            continue
    return max(sizes) if sizes else None


def host_benchmarks(rows_measured: tuple[int, ...] = ROWS_MEASURED, pool_bytes: int = 128 << 20,
                    bandwidth_shape: tuple[int, int] = (8192, 4096)) -> dict[str, Callable[[], None]]:
    """The micro-benchmarks of the module docstring, by name (``host_from_medians`` reads their times).

    ``pool_bytes``: the float32 1024 x 1024 weight matrices the products cycle through (128 MiB by
    default, larger than any CPU cache); ``bandwidth_shape``: the matrix the matrix-vector product
    reads (128 MiB by default)."""
    g = torch.Generator().manual_seed(0)
    pool = itertools.cycle([torch.randn(1024, 1024, generator=g) for _ in range(max(1, pool_bytes // (4 << 20)))])
    benchmarks: dict[str, Callable[[], None]] = {}
    resident = torch.randn(1024, 1024, generator=g)            # 4 MiB: in the last-level cache once read
    for rows in rows_measured:
        a = torch.randn(rows, 1024, generator=g)
        benchmarks[f"rows:{rows}"] = lambda a=a: nn.functional.linear(a, next(pool))

        def cached(a=a) -> None:
            for _ in range(WARM_REPEATS):
                nn.functional.linear(a, resident)
        benchmarks[f"cached:{rows}"] = cached
    kernel = torch.randn(16, 16, 3, 3, generator=g)
    for maps in (1, CONV_BATCH):
        image = torch.randn(maps, 16, 32, 32, generator=g)

        def convolutions(image=image) -> None:
            for _ in range(WARM_REPEATS):
                nn.functional.conv2d(image, kernel, stride=2, padding=1)
        benchmarks["conv" if maps == 1 else "conv_batched"] = convolutions

    w, v = torch.randn(*bandwidth_shape, generator=g), torch.randn(bandwidth_shape[1], generator=g)
    benchmarks["bandwidth"] = lambda: w @ v
    numbers = torch.randn(256, 256, generator=g)

    def element_wise() -> None:
        for _ in range(WARM_REPEATS):
            nn.functional.gelu(numbers)
            numbers + numbers
            numbers.softmax(-1)

    x, small_w, small_b = torch.randn(1, 16, generator=g), torch.randn(16, 16, generator=g), torch.randn(16, generator=g)

    def small_ops() -> None:           # the kinds of operation a layer is made of
        y = x
        for _ in range(TINY_STEPS):
            y = nn.functional.linear(y, small_w, small_b)
            y = nn.functional.gelu(nn.functional.layer_norm(y, (16,), small_b, small_b)) + x

    def views() -> None:
        y = x
        for _ in range(TINY_STEPS):
            y = y.view(16).unsqueeze(0)

    tiny = _tiny_layers()
    benchmarks.update({"element_wise": element_wise, "ops": small_ops, "views": views, "module": lambda: tiny(x)})
    return {name: _in_inference_mode(fn) for name, fn in benchmarks.items()}


def _in_inference_mode(fn: Callable[[], object]) -> Callable[[], None]:
    def run() -> None:
        with torch.inference_mode():
            fn()
    return run


def host_from_medians(medians_ms: dict[str, float], threads: int, bandwidth_shape: tuple[int, int] = (8192, 4096),
                      cache_bytes: float | None = None) -> HostConstants:
    """The constants from the medians (ms) of ``host_benchmarks()``'s runs; ``cache_bytes``: the
    last-level cache's size (``last_level_cache_bytes()``; None: every weight read from memory)."""
    seconds = {name: ms / 1e3 for name, ms in medians_ms.items()}

    def rates(prefix: str, repeats: int) -> tuple[tuple[int, float], ...]:
        return tuple(sorted((int(name.split(":")[1]), repeats * 2.0 * int(name.split(":")[1]) * 1024 * 1024 / t)
                            for name, t in seconds.items() if name.startswith(prefix)))
    conv_flops = WARM_REPEATS * 2.0 * CONV_ROWS * 16 * 16 * 9
    benchmarks = host_benchmarks(rows_measured=(), pool_bytes=0, bandwidth_shape=(1, 1))
    counted = {name: profile(benchmarks[name], []) for name in ("ops", "views", "element_wise")}
    host = HostConstants(flop_rate=rates("rows:", 1), cached_flop_rate=rates("cached:", WARM_REPEATS) or None,
                         cache_bytes=cache_bytes, conv_rate=conv_flops / seconds["conv"],
                         conv_batched_rate=CONV_BATCH * conv_flops / seconds["conv_batched"] if "conv_batched" in seconds
                         else None,
                         bandwidth=4.0 * bandwidth_shape[0] * bandwidth_shape[1] / seconds["bandwidth"],
                         element_s=0.0, op_overhead_s=seconds["ops"] / counted["ops"].ops, module_overhead_s=0.0,
                         threads=threads, view_overhead_s=seconds["views"] / counted["views"].ops)
    elements = sum(op.elements for op in counted["element_wise"].per_op)
    host = replace(host, element_s=max(0.0, seconds["element_wise"] - counted["element_wise"].overhead_s(host)) / elements)
    tiny = _tiny_layers()
    layers = profile(lambda: tiny(torch.zeros(1, 16)), [tiny])
    return replace(host, module_overhead_s=max(0.0, seconds["module"] - layers.predict_s(host)) / layers.module_calls)


def measure_host(threads: int, repeats: int = 20) -> HostConstants:
    """Measure the constants on this machine at ``threads`` threads (medians over ``repeats``
    interleaved rounds of ``host_benchmarks``)."""
    medians = interleaved_median_ms(host_benchmarks(), repeats, 3, threads)
    return host_from_medians({name: stats["median"] for name, stats in medians.items()}, threads,
                             cache_bytes=last_level_cache_bytes())


# A GPU's data-sheet constants (not measured here): float32 without tensor cores (PyTorch's default
# for float32 matrix products) at every row count, HBM3 bandwidth (an element-wise operation reads
# and writes 4 bytes per element at it), and two ways of driving it: eager PyTorch, with an assumed
# 6 us per operation (dispatch and kernel launch) and the host's Python around every module (the
# measured host's module overhead, ``gpu_constants``); and a captured CUDA graph replayed, with an
# assumed 1 us between kernels and no Python.
_H100 = {"flop_rate": ((1, 67e12),), "conv_rate": 67e12, "bandwidth": 3.35e12, "element_s": 4 * 2 / 3.35e12}
GPU_SPECS = {"nvidia-h100-sxm, eager": {**_H100, "op_overhead_s": 6e-6, "python": True},
             "nvidia-h100-sxm, cuda graph": {**_H100, "op_overhead_s": 1e-6, "python": False}}


def gpu_constants(name: str, host: HostConstants) -> HostConstants:
    """The cost model's constants for GPU ``name`` of ``GPU_SPECS``, driven from ``host`` (whose
    Python module overhead an eager GPU pass pays too)."""
    spec = dict(GPU_SPECS[name])
    python = spec.pop("python")
    return HostConstants(**spec, module_overhead_s=host.module_overhead_s if python else 0.0, threads=0)
