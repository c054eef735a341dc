"""Input budgets: the most of each thing a hostile or mistaken input may make nocsforge read or
allocate, each with a default and an environment variable that overrides it.

| budget | default | override |
|---|---|---|
| YAML file size (scene, training, study configs, intrinsics sidecars) | 1 MiB | ``NOCSFORGE_MAX_YAML_BYTES`` |
| YAML values with aliases expanded | 100,000 | ``NOCSFORGE_MAX_YAML_NODES`` |
| one frame's memory times the worker processes (``generate``) | the memory available now | ``NOCSFORGE_MAX_FRAME_MEMORY_MB`` |

Mesh faces are the scene's ``max_faces`` / ``face_budget`` keys (``datagen.assets.mesh_index``);
pickles are bounded by :mod:`nocsforge_core.safe_pickle` (no allocation past the file's size).
Read at each use, so a changed variable applies to the next call.
"""
from __future__ import annotations

import os

# The largest config shipped is 5 KB; 1 MiB of YAML already composes to ~250,000 nodes (~150 MB
# of PyYAML objects) before the node count can be checked, so the size is checked first.
MAX_YAML_BYTES = 1 << 20
# The largest config we ship has a few hundred values, while an alias bomb (a list of aliases of
# lists of aliases ...) reaches billions in a few hundred bytes.
MAX_YAML_NODES = 100_000


def env_budget(variable: str, default: int) -> int:
    """The budget ``variable`` sets in the environment (a positive integer), else ``default``;
    a ValueError naming the variable when it is set to anything else."""
    text = os.environ.get(variable)
    if text is None or text.strip() == "":
        return default
    try:
        value = int(text.strip().replace("_", ""))
    except ValueError:
        value = 0
    if value <= 0:
        raise ValueError(f"environment variable {variable}={text!r}: expected a positive integer "
                          f"(default {default})")
    return value


def yaml_bytes() -> int:
    return env_budget("NOCSFORGE_MAX_YAML_BYTES", MAX_YAML_BYTES)


def yaml_nodes() -> int:
    return env_budget("NOCSFORGE_MAX_YAML_NODES", MAX_YAML_NODES)


def available_memory_bytes() -> int | None:
    """``MemAvailable`` of /proc/meminfo (what the kernel can give without swapping), bounded
    by the process's address-space limit (``ulimit -v``) when one is set; None where neither
    is known (not Linux)."""
    import resource

    found = None
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    found = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError):
        pass
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        found = soft if found is None else min(found, soft)
    return found


def frame_memory_budget() -> tuple[int | None, str]:
    """(bytes a run's frames may use together, where that number comes from)."""
    mb = os.environ.get("NOCSFORGE_MAX_FRAME_MEMORY_MB")
    if mb is not None and mb.strip():
        return env_budget("NOCSFORGE_MAX_FRAME_MEMORY_MB", 1) * (1 << 20), "NOCSFORGE_MAX_FRAME_MEMORY_MB"
    return available_memory_bytes(), "available memory"
