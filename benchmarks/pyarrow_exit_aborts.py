"""How often does a process abort at exit after reading Parquet with pyarrow? (the figure behind
tests/test_defects.py::test_processes_that_read_the_name_cache_exit_cleanly)

Starts ``--processes`` fresh interpreters, 4 at a time, each reading a small name-embedding cache
12 times through ``pipeline.names.NameEmbeddingCache`` (what the test runs) and, with ``--bare``,
through a bare ``pq.read_table`` of an in-memory buffer instead; counts non-zero exits (SIGABRT:
"terminate called without an active exception"), once with pyarrow's default memory pool and once
with ``ARROW_DEFAULT_MEMORY_POOL=system``.

    python benchmarks/pyarrow_exit_aborts.py --processes 200 [--bare]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CACHE_READ = "import sys\nfrom pipeline.names import NameEmbeddingCache\nfor _ in range(12):\n    NameEmbeddingCache(sys.argv[1])\n"
BARE_READ = ("import sys, pyarrow as pa, pyarrow.parquet as pq\nfor _ in range(12):\n"
             "    pq.read_table(pa.BufferReader(open(sys.argv[1], 'rb').read()), use_threads=False, pre_buffer=False)\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--processes", type=int, default=200)
    parser.add_argument("--bare", action="store_true", help="read with a bare pq.read_table, not the cache")
    args = parser.parse_args()

    from pipeline.names import BuiltinNameEncoder, NameEmbeddingCache

    path = Path(tempfile.mkdtemp(prefix="exit-aborts-")) / "name_embeddings.parquet"
    NameEmbeddingCache(path).fill(BuiltinNameEncoder(), [f"Joint{i}" for i in range(8)])
    script = BARE_READ if args.bare else CACHE_READ
    for label, extra in (("default memory pool", {}), ("ARROW_DEFAULT_MEMORY_POOL=system",
                                                        {"ARROW_DEFAULT_MEMORY_POOL": "system"})):
        env = dict(os.environ, **extra)
        aborted = 0
        for _ in range(max(1, args.processes // 4)):
            procs = [subprocess.Popen([sys.executable, "-c", script, str(path)], stderr=subprocess.PIPE, env=env,
                                      cwd=str(ROOT)) for _ in range(4)]
            aborted += sum(1 for p in procs if p.wait(timeout=300) != 0)
        print(f"{label}: {aborted} of {max(1, args.processes // 4) * 4} processes aborted at exit", flush=True)


if __name__ == "__main__":
    main()
