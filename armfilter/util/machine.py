"""What the CPU can do, read at run time: for precision choices and for every benchmark's header."""
from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from functools import lru_cache

REPORTED_FLAGS = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "avx512_fp16", "amx_tile", "neon", "asimd")


@dataclass(frozen=True)
class Machine:
    cpu_model: str
    flags: frozenset[str]
    cores: int

    @property
    def native_bf16(self) -> bool:
        """bfloat16 matmuls in hardware (AMX or AVX-512 BF16); elsewhere torch emulates them,
        several times slower than float32."""
        return bool({"amx_bf16", "avx512_bf16"} & self.flags)

    def describe(self, threads: int | None = None, precision: str | None = None) -> str:
        import torch

        flags = " ".join(f for f in REPORTED_FLAGS if f in self.flags) or "none of " + ",".join(REPORTED_FLAGS)
        parts = [f"CPU: {self.cpu_model}", f"{self.cores} cores", f"instruction sets: {flags}",
                 f"torch {torch.__version__} threads {threads if threads is not None else torch.get_num_threads()}"]
        if precision:
            parts.append(f"precision {precision}")
        if torch.cuda.is_available():
            parts.append(f"GPU: {torch.cuda.get_device_name(0)}")
        return "; ".join(parts)


@lru_cache(maxsize=1)
def this_machine() -> Machine:
    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name":
                    model = value.strip()
                elif key in ("flags", "Features") and not flags:
                    flags = set(value.split())
    except OSError:  # not Linux: no flags known, so no native bf16 is assumed
        pass
    return Machine(model, frozenset(flags), os.cpu_count() or 1)
