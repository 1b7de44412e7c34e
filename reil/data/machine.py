"""What a result was computed on: one record for run.json and every benchmark's JSON.

Learning here is deterministic under a seed on one machine, not across machines (XLA compiles
for the CPU it finds: another instruction set rounds differently, and a learning run amplifies
the difference). So a run records the machine it was started on, and two runs of one seed that
part can be told apart from a bug by reading it.
"""
from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    """The CPU's model name (`/proc/cpuinfo` on Linux; `platform.processor()` elsewhere, which on
    Linux says only `x86_64`)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def describe() -> dict:
    import jax
    import jaxlib

    return {"cpu": cpu_model(), "cpus": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()]}
