"""The machine's fast path (core.agents.fast_path) and the simulator benchmark's JaxMARL column."""

from __future__ import annotations

import json
import sys

import core.sim.bench as sim_bench
from core.agents.fast_path import choose_threads, fast_path, native_bf16


def test_bf16_only_where_the_cpu_has_native_bf16(tmp_path) -> None:
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f amx_bf16 amx_tile\n")
    assert native_bf16(cpuinfo) == (True, "the CPU has amx_bf16")
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_vnni\n")
    assert native_bf16(cpuinfo)[0] is False
    assert native_bf16(tmp_path / "missing") == (False, f"no CPU flags in {tmp_path / 'missing'}")
    path = fast_path(cpuinfo=cpuinfo, cores=2, load=0.0)
    assert (path.bf16, path.threads) == (False, 1) and "float32" in path.describe()


def test_threads_leave_the_busy_cores_alone() -> None:
    assert choose_threads(1, 0.0)[0] == 1
    assert choose_threads(2, 0.0)[0] == 1  # a second thread stalls as soon as anything else runs
    assert choose_threads(8, 0.0)[0] == 8
    assert choose_threads(8, 5.2)[0] == 3
    assert choose_threads(8, 20.0)[0] == 1


def test_bench_sim_puts_the_reference_beside_batlab(tmp_path, monkeypatch) -> None:
    fake = tmp_path / "jaxmarl_bench.py"
    fake.write_text("import json, sys\nfor b in sys.argv[3:]:\n"
                    "    print(json.dumps({'implementation': 'jaxmarl step_env', 'batch': int(b), 'steps': 1000 * int(b),"
                    " 'seconds': 1.0}))\n")
    monkeypatch.setattr(sim_bench, "JAXMARL_SCRIPT", fake)
    report = sim_bench.run_benchmark(layouts=("coordination_ring",), batches=(64,), seconds=0.1,
                                     extra_variants=False, reference_interpreter=sys.executable)
    row = report["summary"][0]
    assert row["jaxmarl_steps_per_s"] == 64_000 and row["ratio_to_jaxmarl"] == round(
        row["batlab_steps_per_s"] / 64_000, 2)
    assert "ratio batlab / JaxMARL" in sim_bench.format_report(report)
    json.dumps(report)
    monkeypatch.delenv("BATLAB_REFERENCE_PYTHON", raising=False)
    monkeypatch.setattr(sim_bench.importlib.util, "find_spec", lambda name: None)
    report = sim_bench.run_benchmark(layouts=("coordination_ring",), batches=(64,), seconds=0.1, extra_variants=False)
    assert "reference not installed" in sim_bench.format_report(report)
