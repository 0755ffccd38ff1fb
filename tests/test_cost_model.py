"""The cost model's counting and arithmetic, the model scales, and ``bench --scales``."""

import json
import math
from dataclasses import replace

import pytest
import torch
from torch import nn

from tsmask_lite.experiments.bench import SHIPPED, main
from tsmask_lite.experiments.scales import QWEN_SHAPES, SCALE_NAMES, crossover, random_observation, scale_model
from tsmask_lite.pipeline.policy import TSMaskPolicy
from tsmask_lite.utils.cost_model import (
    CONV_BATCH,
    CONV_ROWS,
    GPU_SPECS,
    ROWS_MEASURED,
    TINY_STEPS,
    HostConstants,
    gpu_constants,
    host_benchmarks,
    host_from_medians,
    last_level_cache_bytes,
    measure_host,
    profile,
)


def test_profile_counts_a_linear_layers_flops_weight_bytes_and_calls():
    layer = nn.Linear(8, 16)
    x = torch.randn(4, 8)
    counted = profile(lambda: layer(x), [layer])
    assert counted.flops == 2 * 4 * 8 * 16
    assert counted.weight_bytes == (16 * 8 + 16) * 4            # the weight and the bias, read once
    assert counted.module_calls == 1 and counted.ops >= 1
    assert profile(lambda: layer(x), []).weight_bytes == 0      # not a parameter of the modules named


def test_an_embedding_lookup_reads_only_its_rows():
    table = nn.Embedding(10_000, 32)
    ids = torch.tensor([[1, 2, 3]])
    assert profile(lambda: table(ids), [table]).weight_bytes == 3 * 32 * 4


def test_attention_flops_are_the_two_products():
    q, k, v = torch.randn(1, 2, 5, 8), torch.randn(1, 2, 7, 8), torch.randn(1, 2, 7, 8)
    counted = profile(lambda: nn.functional.scaled_dot_product_attention(q, k, v), [])
    assert counted.flops == 2 * 2 * 5 * 7 * (8 + 8)


def test_an_einsum_is_a_product_of_its_contracted_indices():
    x, rotation = torch.randn(2, 4, 10, 16), torch.randn(10, 16, 12)
    (op,) = profile(lambda: torch.einsum("...nd,nde->...ne", x, rotation), []).per_op
    assert (op.kind, op.name, op.flops, op.rows) == ("product", "einsum", 2 * 2 * 4 * 10 * 16 * 12, 2 * 4 * 10)
    a, b = torch.randn(3, 5), torch.randn(5, 7)
    (op,) = profile(lambda: torch.einsum("ij,jk", a, b), []).per_op          # implicit output "ik"
    assert op.flops == 2 * 3 * 5 * 7


def test_a_view_takes_the_view_price():
    host = HostConstants(flop_rate=((1, 1e9),), conv_rate=1e9, bandwidth=1e9, element_s=0.0, op_overhead_s=2e-6,
                         module_overhead_s=0.0, threads=1, view_overhead_s=0.5e-6)
    x = torch.randn(4)
    assert math.isclose(profile(lambda: x.view(2, 2), []).predict_s(host), 0.5e-6)
    assert math.isclose(profile(lambda: x + x, []).predict_s(host), 2e-6)
    assert math.isclose(profile(lambda: x.view(2, 2), []).overhead_s(replace(host, view_overhead_s=None)), 2e-6)


def test_the_constants_come_from_the_benchmarks_times():
    benchmarks = host_benchmarks(rows_measured=(1, 32), pool_bytes=8 << 20, bandwidth_shape=(64, 32))
    assert set(benchmarks) == {"rows:1", "rows:32", "cached:1", "cached:32", "conv", "conv_batched", "bandwidth",
                               "element_wise", "ops", "views", "module"}
    ops, views = (profile(benchmarks[n], []) for n in ("ops", "views"))
    assert all(op.kind != "view" for op in ops.per_op) and [op.kind for op in views.per_op] == ["view"] * 2 * TINY_STEPS
    medians = {"rows:1": 1.0, "rows:32": 4.0, "cached:1": 2.0, "cached:32": 4.0, "conv": 1.0, "conv_batched": 4.0,
               "bandwidth": 10.0, "element_wise": 8.0, "ops": ops.ops * 1e-3, "views": 2 * TINY_STEPS * 0.5e-3,
               "module": 1.0}
    host = host_from_medians(medians, threads=1, cache_bytes=32 << 20)
    assert host.flop_rate == ((1, 2 * 1024 * 1024 / 1e-3), (32, 2 * 32 * 1024 * 1024 / 4e-3))
    assert host.cached_flop_rate == ((1, 8 * 2 * 1024 * 1024 / 2e-3), (32, 8 * 2 * 32 * 1024 * 1024 / 4e-3))
    assert host.cache_bytes == 32 << 20 and host_from_medians(medians, threads=1).cache_bytes is None
    assert math.isclose(host.bandwidth, 4 * 8192 * 4096 / 10e-3)
    assert math.isclose(host.op_overhead_s, 1e-6) and math.isclose(host.view_overhead_s, 0.5e-6)
    assert math.isclose(host.conv_rate, 8 * 2 * 16 ** 4 * 9 / 1e-3)                  # 8 convolutions per run
    assert math.isclose(host.conv_batched_rate, 16 * 8 * 2 * 16 ** 4 * 9 / 4e-3)     # of 16 maps each
    assert math.isclose(host.element_s, (8e-3 - 24e-6) / (24 * 65536), rel_tol=1e-3)  # less 24 operations' price
    assert 0 < host.module_overhead_s < 1e-3 / 129                                    # 1 + 32 + 96 module calls
    assert measure_host(1, repeats=1).flop_rate[-1][0] == ROWS_MEASURED[-1]


def test_prediction_is_the_slower_of_arithmetic_and_weight_reads_plus_overheads():
    host = HostConstants(flop_rate=((1, 1e9), (100, 1e11)), conv_rate=1e9, bandwidth=1e9, element_s=1e-9,
                         op_overhead_s=1e-6, module_overhead_s=2e-6, threads=1)
    assert host.rate(1) == 1e9 and host.rate(100) == 1e11 and host.rate(1000) == 1e11
    assert math.isclose(host.rate(10), 1e9 + (1e11 - 1e9) * 0.5)            # linear in log(rows)
    layer = nn.Linear(1000, 1000, bias=False)
    x1, x100 = torch.randn(1, 1000), torch.randn(100, 1000)
    one_row = profile(lambda: layer(x1), [layer])
    # 2e6 FLOPs at 1e9/s = 2 ms against 4e6 bytes at 1e9/s = 4 ms: bandwidth-bound
    assert math.isclose(one_row.predict_s(host), 4e-3 + one_row.ops * 1e-6 + 2e-6)
    many_rows = profile(lambda: layer(x100), [layer])
    # 2e8 FLOPs at 1e11/s = 2 ms against the same 4 ms of weights: still the weights
    assert math.isclose(many_rows.predict_s(host), 4e-3 + many_rows.ops * 1e-6 + 2e-6)
    x = torch.randn(1000)
    gelu = profile(lambda: nn.functional.gelu(x), [])
    assert gelu.flops == 0 and math.isclose(gelu.predict_s(host), 1000 * 1e-9 + 1e-6)     # element-wise work
    view = profile(lambda: x.view(10, 100), [])
    assert math.isclose(view.predict_s(host), 1e-6)                                     # a view writes nothing


def test_a_weight_read_again_within_the_cache_takes_the_cached_rate():
    first, second = nn.Linear(256, 256, bias=False), nn.Linear(512, 512, bias=False)
    x, y = torch.randn(1, 256), torch.randn(1, 512)
    counted = profile(lambda: (first(x), second(y), first(x), first(x)), [first, second])
    reuse = [op.reuse_bytes for op in counted.per_op if op.kind == "product"]
    # first read, first read, then the other layer's bytes and its own since, then only its own
    assert reuse == [math.inf, math.inf, (512 * 512 + 256 * 256) * 4, 256 * 256 * 4]
    attention = profile(lambda: nn.functional.scaled_dot_product_attention(*torch.randn(3, 1, 2, 4, 8)), [])
    assert attention.per_op[0].reuse_bytes == 0                     # no weights: its operands are in cache
    host = HostConstants(flop_rate=((1, 1e9),), conv_rate=1e9, bandwidth=1e9, element_s=0.0, op_overhead_s=0.0,
                         module_overhead_s=0.0, threads=1, cached_flop_rate=((1, 4e9),), cache_bytes=300_000)
    flops = 2 * 256 * 256
    # from memory: the weight read (262,144 bytes at 1e9/s) outlasts the arithmetic; again within the
    # cache's 300,000 bytes: the arithmetic at the cached rate; after the 1 MiB layer: from memory again
    expected = [256 * 256 * 4 / 1e9, 512 * 512 * 4 / 1e9, 256 * 256 * 4 / 1e9, flops / 4e9]
    assert math.isclose(counted.predict_s(host), sum(expected))
    assert math.isclose(counted.predict_s(replace(host, cache_bytes=None)), sum(expected[:3]) + 256 * 256 * 4 / 1e9)


def test_a_convolutions_rate_follows_its_output_positions():
    host = HostConstants(flop_rate=((1, 1e9),), conv_rate=1e9, bandwidth=1e9, element_s=0.0, op_overhead_s=0.0,
                         module_overhead_s=0.0, threads=1, conv_batched_rate=3e9)
    assert host.conv(CONV_ROWS) == 1e9 and host.conv(CONV_BATCH * CONV_ROWS) == 3e9 and host.conv(10 ** 9) == 3e9
    assert math.isclose(host.conv(CONV_ROWS * math.sqrt(CONV_BATCH)), 2e9)          # linear in log(rows)
    assert replace(host, conv_batched_rate=None).conv(10 ** 9) == 1e9


def test_the_last_level_cache_size_is_read_or_none():
    size = last_level_cache_bytes()
    assert size is None or (isinstance(size, int) and size >= 1 << 16)


def test_an_eager_gpu_pays_the_hosts_python_overhead_and_a_graph_does_not():
    host = HostConstants(flop_rate=((1, 1e10),), conv_rate=1e10, bandwidth=1e10, element_s=1e-9, op_overhead_s=5e-6,
                         module_overhead_s=7e-6, threads=1)
    gpus = {name: gpu_constants(name, host) for name in GPU_SPECS}
    assert {g.module_overhead_s for g in gpus.values()} == {7e-6, 0.0}
    assert all(g.bandwidth > 1e12 for g in gpus.values())


def test_larger_scales_keep_the_course_inputs_and_align_one_block_per_layer():
    policy, _ = TSMaskPolicy.load(SHIPPED)
    course = policy.model
    model = scale_model("qwen-6x256", course)
    shape = QWEN_SHAPES["qwen-6x256"]
    assert model.backbone.num_layers == model.expert.config.num_layers == shape.layers
    assert model.expert.config.width == shape.width // 2 and (model.T, model.D) == (course.T, course.D)
    tokens = model.decode(random_observation(model.backbone.config, 2), num_iters=2, greedy=True)
    assert tokens.shape == (2, course.T, course.D)
    assert scale_model("course", course) is course
    with pytest.raises(ValueError, match="unknown scale 'qwen-7b'"):
        scale_model("qwen-7b", course)


def test_crossover_names_the_first_scale_past_the_factor():
    rows = [{"name": name, "points": [{"batch": 1, "threads": 1, "ar_vs_remask": ratio}],
             "gpu_predicted": {gpu: [{"batch": 1, "ar_vs_remask": 2 * ratio}] for gpu in GPU_SPECS}}
            for name, ratio in zip(SCALE_NAMES, (1.0, 1.6, 3.5, 4.0))]
    found = crossover(rows)
    assert found["cpu_measured"] == {"first_scale": SCALE_NAMES[2], "max_ratio": 4.0, "max_ratio_scale": SCALE_NAMES[3]}
    assert all(g["first_scale"] == SCALE_NAMES[1] for g in found["gpu_predicted"].values())
    rows[2]["points"][0]["ar_vs_remask"] = rows[3]["points"][0]["ar_vs_remask"] = 2.0
    assert crossover(rows)["cpu_measured"]["first_scale"] is None


def test_bench_scales_writes_one_row_per_scale_with_predictions(tmp_path):
    path = tmp_path / "bench.json"
    main(["--repeats", "1", "--scales", "course", "--scale-batches", "1", "--scale-repeats", "1",
          "--json", str(path)])
    result = json.loads(path.read_text())
    (row,) = result["scales"]
    assert row["name"] == "course" and row["params"] > 0
    for key in ("remask_ms", "ar_ms", "regression_ms"):
        assert row[key] > 0
        for point in row["points"]:
            assert point["predicted_ms"][key] > 0 and point["profile"][key]["ops"] > 0
            assert point["host"]["op_overhead_s"] > 0 and point["host"]["view_overhead_s"] >= 0
    assert {p["threads"] for p in row["points"]} == {1, torch.get_num_threads()}
    assert set(result["hosts"]) == {str(p["threads"]) for p in row["points"]}
    assert set(result["crossover"]) == {"factor", "cpu_measured", "gpu_predicted"}
