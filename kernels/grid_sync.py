"""Grid-wide synchronisation and L2 access for kernels whose blocks are all resident at once, as
Warp native functions: barriers and flags on an ``int`` counter array, a device fence, the SM's cycle
counter and loads that bypass L1 (what another block wrote in the same launch).

Barriers and flags are as in CUTLASS's ``GenericBarrier``: arrive with ``fence.acq_rel.gpu`` and a
relaxed ``red``, wait by spinning on ``ld.acquire.gpu``, the block's barrier ordering the other
threads' accesses around the first thread's (rather than ``__threadfence`` before and after a
volatile spin). On the CPU, where such kernels run one launch per phase and a block is one thread,
every synchronisation is a no-op and the loads are plain loads.
"""

from __future__ import annotations

import warp as wp

_RELEASE = (
    'asm volatile("fence.acq_rel.gpu;\\n\\tred.relaxed.gpu.global.{op}.s32 [%0], %1;" :: "l"(p), "r"(v) : "memory");'
)


_RELEASE_ADD = _RELEASE.format(op="add")


_RELEASE_MAX = _RELEASE.format(op="max")


_ACQUIRE_SPIN = """int seen;
    do {
        asm volatile("ld.acquire.gpu.global.b32 %0, [%1];" : "=r"(seen) : "l"(p) : "memory");
    } while (seen < target);"""


_GRID_BARRIER = f"""
#if defined(__CUDA_ARCH__)
__syncthreads();
if (threadIdx.x == 0) {{
    int* p = counter.data + index;
    int v = 1;
    {_RELEASE_ADD}
    {_ACQUIRE_SPIN}
}}
__syncthreads();
#endif
return 0;
"""


_GRID_ARRIVE = f"""
#if defined(__CUDA_ARCH__)
__syncthreads();
if (threadIdx.x == 0) {{
    int* p = counter.data + index;
    int v = 1;
    {_RELEASE_ADD}
}}
#endif
return 0;
"""


_SIGNAL = f"""
#if defined(__CUDA_ARCH__)
__syncthreads();
if (threadIdx.x == 0) {{
    int* p = counter.data + index;
    int v = value;
    {_RELEASE_MAX}
}}
#endif
return 0;
"""


_GRID_WAIT = f"""
#if defined(__CUDA_ARCH__)
if (threadIdx.x == 0) {{
    int* p = counter.data + index;
    {_ACQUIRE_SPIN}
}}
__syncthreads();
#endif
return 0;
"""


_WARP_WAIT = f"""
#if defined(__CUDA_ARCH__)
if ((threadIdx.x & 31) == 0) {{
    int* p = counter.data + index;
    {_ACQUIRE_SPIN}
}}
__syncwarp();
#endif
return 0;
"""


_FENCE = """
#if defined(__CUDA_ARCH__)
__threadfence();
#endif
return 0;
"""


_LOAD_CG = """
#if defined(__CUDA_ARCH__)
return __ldcg(&a.data[i * a.shape[1] + j]);
#else
return a.data[i * a.shape[1] + j];
#endif
"""


_LOAD_CG3 = """
#if defined(__CUDA_ARCH__)
return __ldcg(&a.data[(i * a.shape[1] + j) * a.shape[2] + k]);
#else
return a.data[(i * a.shape[1] + j) * a.shape[2] + k];
#endif
"""


_CLOCK = """
#if defined(__CUDA_ARCH__)
return (wp::int64)clock64();
#else
return (wp::int64)0;
#endif
"""


@wp.func_native(_GRID_BARRIER)
def grid_barrier(counter: wp.array[int], index: int, target: int) -> int:
    """Every block of the grid waits here until ``target`` blocks have arrived at barrier
    ``index`` (``counter[index]``, zero at the launch); orders all their earlier writes before
    everyone's later reads. A no-op on the CPU (one launch per phase)."""
    ...


@wp.func_native(_GRID_ARRIVE)
def grid_arrive(counter: wp.array[int], index: int) -> int:
    """Arrive at barrier ``index`` without waiting there (a factor block, ahead of the phases it
    skips). A no-op on the CPU."""
    ...


@wp.func_native(_SIGNAL)
def signal(counter: wp.array[int], index: int, value: int) -> int:
    """Raise ``counter[index]`` to ``value`` after this block's earlier writes (a flag that
    :func:`grid_wait` reads). A no-op on the CPU."""
    ...


@wp.func_native(_GRID_WAIT)
def grid_wait(counter: wp.array[int], index: int, target: int) -> int:
    """Wait until ``counter[index] >= target`` (a barrier this block arrived at ahead, or a
    :func:`signal`); orders the writes before it before this block's later reads. A no-op on the
    CPU."""
    ...


@wp.func_native(_WARP_WAIT)
def warp_wait(counter: wp.array[int], index: int, target: int) -> int:
    """:func:`grid_wait` for the calling warp alone (every lane of it calls): its first lane waits
    until ``counter[index] >= target``, then orders the writes before it before the warp's later
    reads. A no-op on the CPU."""
    ...


@wp.func_native(_FENCE)
def fence() -> int:
    """Order this thread's writes before its later accesses for the whole device (``__threadfence``)."""
    ...


@wp.func_native(_CLOCK)
def clock() -> wp.int64:
    """The SM's cycle counter (``clock64``; comparable within a block only); 0 on the CPU."""
    ...


@wp.func_native(_LOAD_CG)
def ldcg(a: wp.array2d[float], i: int, j: int) -> float:
    """``a[i, j]`` from L2 (what another block wrote in this launch)."""
    ...


@wp.func_native(_LOAD_CG3)
def ldcg3(a: wp.array3d[float], i: int, j: int, k: int) -> float:
    """``a[i, j, k]`` from L2."""
    ...
