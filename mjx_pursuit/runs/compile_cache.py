"""JAX's persistent compilation cache: a later process running the same programs loads
them instead of compiling. `eval` spends most of its start-up compiling the same two
programs (the env's placement check and the evaluation scan), so the CLI keeps it on.

XLA compiles CPU programs for the host's instruction set, so on a CPU the cache lives in a
subdirectory named for the CPU model, its feature flags and the JAX build: a cache in a
home directory shared by unlike machines never hands one a program built for another.
"""

from __future__ import annotations

import hashlib
import platform
from pathlib import Path

import jax
import jaxlib

DEFAULT_DIR = "~/.cache/mjx_pursuit/xla"


def host_tag() -> str:
    """`cpu-<hash>` of the CPU model, its flags, the machine type and the JAX versions."""
    try:
        info = Path("/proc/cpuinfo").read_text().splitlines()
        ident = "".join(sorted({ln for ln in info if ln.startswith(("model name", "flags"))}))
    except OSError:
        ident = platform.processor()
    ident += f" {platform.machine()} jax {jax.__version__} jaxlib {jaxlib.__version__}"
    return "cpu-" + hashlib.sha256(ident.encode()).hexdigest()[:12]


def enable_compile_cache(directory: str | Path) -> Path:
    """Keep the cache in `directory` (created; on a CPU, in its `host_tag()` subdirectory);
    programs compiled in at least a second are kept. Returns the directory used."""
    path = Path(directory).expanduser().resolve()
    if jax.default_backend() == "cpu":
        path = path / host_tag()
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path
