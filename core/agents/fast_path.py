"""The fast CPU path of this machine: bfloat16 autocast or not, and how many torch threads, each with its reason.

Machines differ. On a CPU with native bf16 (AMX or AVX512_BF16) autocast roughly doubles training throughput; on one
without it, the same autocast is emulated and several times slower (2026-12-17, a 2-core AMD EPYC without AVX-512:
PPO 1,986 env-steps/s in float32 against 274 with bf16). And on a 2-core machine shared with anything else, two torch
threads wait on each other: one evaluation cell took 71 s with 2 threads and 4.0 s with 1 while other processes ran
(2026-12-17). ``fast_path()`` decides both from the CPU's flags, the usable cores and the load; the benchmarks, the
evaluation commands and the dashboard's server use it, and print its reasons. Neither choice changes an evaluation's
numbers: the network's forward gives the same bits with 1 and 2 threads (tested), and bf16 is used for training only.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

CPUINFO = Path("/proc/cpuinfo")
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")
FEW_CORES = 2
"""At most this many usable cores: one torch thread (a second thread only helps on an otherwise idle machine)."""


@dataclass(frozen=True)
class FastPath:
    """What ``fast_path()`` chose for this machine, and why (printed by the benchmarks, stored in their reports)."""

    bf16: bool
    """Whether bfloat16 autocast is the faster way to train here (native bf16 instructions)."""
    bf16_reason: str
    threads: int
    """torch CPU threads for this process."""
    threads_reason: str
    capability: str
    """torch's own name for the vector instructions it dispatches to (``torch.backends.cpu.get_cpu_capability()``)."""

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    def describe(self) -> str:
        return (f"fast path: {'bf16 autocast' if self.bf16 else 'float32'} ({self.bf16_reason}); {self.threads} torch "
                f"thread{'s' if self.threads != 1 else ''} ({self.threads_reason}); torch dispatches {self.capability}")


def cpu_flags(cpuinfo: Path = CPUINFO) -> set[str]:
    """The CPU's feature flags (the first ``flags`` line of /proc/cpuinfo; empty where there is none)."""
    try:
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def native_bf16(cpuinfo: Path = CPUINFO) -> tuple[bool, str]:
    """Whether the CPU has native bf16 instructions (AMX or AVX512_BF16), and why it was decided so."""
    flags = cpu_flags(cpuinfo)
    if not flags:
        return False, f"no CPU flags in {cpuinfo}"
    native = sorted(flags & set(NATIVE_BF16_FLAGS))
    if native:
        return True, f"the CPU has {', '.join(native)}"
    return False, "the CPU has no amx_bf16 or avx512_bf16: bf16 would be emulated"


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def choose_threads(cores: int, load: float) -> tuple[int, str]:
    """Torch threads for ``cores`` usable cores with a 1-minute load average of ``load`` (other processes)."""
    if cores <= FEW_CORES:
        return 1, f"{cores} usable cores: a second thread stalls whenever anything else runs"
    free = max(1, min(cores, round(cores - load)))
    return free, f"{cores} usable cores, load {load:.1f}"


def fast_path(*, cpuinfo: Path = CPUINFO, cores: int | None = None, load: float | None = None) -> FastPath:
    """The fast path of this machine (arguments other than the defaults are for tests)."""
    bf16, bf16_reason = native_bf16(cpuinfo)
    cores = usable_cores() if cores is None else cores
    if load is None:
        try:
            load = os.getloadavg()[0]
        except OSError:
            load = 0.0
    threads, threads_reason = choose_threads(cores, load)
    return FastPath(bf16, bf16_reason, threads, threads_reason, torch.backends.cpu.get_cpu_capability())


def apply_threads(threads: int | None = None) -> int:
    """Use ``threads`` torch threads from now on (None: ``fast_path()``'s choice); returns the number set."""
    chosen = fast_path().threads if threads is None else threads
    torch.set_num_threads(chosen)
    return chosen


__all__ = ["FastPath", "apply_threads", "choose_threads", "cpu_flags", "fast_path", "native_bf16", "usable_cores"]
