"""Process-level malloc setting for long runs (fe2_dolfinx._platform)."""
import subprocess
import sys
import textwrap


def test_heap_fragmentation_limit_returns_large_frees_to_the_system():
    """Allocate and free many 8 MB blocks interleaved with small live ones (what the batched
    micro assembly does): with glibc's dynamic mmap threshold the freed memory stays in the
    heap (RSS stays up); with the threshold fixed at 1 MB it goes back (RSS falls). Each case
    runs in a fresh interpreter, since the setting is process-wide."""
    code = textwrap.dedent('''
        import sys, numpy as np
        from fe2_dolfinx._platform import limit_heap_fragmentation
        if sys.argv[1] == "on":
            assert limit_heap_fragmentation()
        def rss():
            return int(open("/proc/self/status").read().split("VmRSS:")[1].split()[0]) // 1024
        keep = []
        for k in range(40):
            a = np.ones(1 << 20)          # 8 MB temporary
            del a                         # a freed 8 MB block raises the dynamic threshold
            b = [np.ones(1 << 20) for _ in range(2)]
            keep.append(np.ones(1000))    # small live block on top of the heap
            del b
        print(rss())
    ''')
    out = {m: int(subprocess.run([sys.executable, "-c", code, m], capture_output=True, text=True,
                                 check=True).stdout.split()[-1]) for m in ("off", "on")}
    assert out["on"] < out["off"] - 8, out
