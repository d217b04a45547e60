"""host_memory: resident size and handing freed heap back to the OS (what training calls and logs)."""

import numpy as np

from sage_jax.training import host_memory


def test_freed_heap_goes_back_to_the_os():
    assert 10 < host_memory.rss_mb() <= host_memory.peak_rss_mb() + 1
    # 500 MB in 100 KB blocks (below glibc's mmap threshold, so they live on the heap); freeing every other
    # one leaves holes that free() keeps mapped and only malloc_trim hands back
    blocks = [np.ones(100 * 1024 // 8) for _ in range(5000)]
    kept = blocks[1::2]
    del blocks
    holes = host_memory.rss_mb()
    assert host_memory.release_freed_memory()
    assert host_memory.rss_mb() < holes - 150
    assert len(kept) == 2500
