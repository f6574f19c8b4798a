"""A two-hidden-layer MLP's forward pass, forward mode and reverse mode, each in one launch, the
activations kept in shared memory (issue 31's fused evaluation, measured by
``benchmarks/bench_fused_mlp.py``).

A block takes ``rows`` points. Each layer multiplies the block's activations, a float16 shared
tile, by ``chunk`` output columns of the transposed weight at a time (``wp.tile_matmul``: cuBLASDx
on CUDA, float32 sums), adds the bias, applies the activation and writes the chunk back as float16
into the next shared tile. Only the inputs and the outputs touch global memory, where the
layer-by-layer path of :mod:`.mlp` writes and reads every hidden activation. The Lagrangian
networks run on it with ``LagrangianWorkspace(fused=...)`` (the planners' ``PlannerConfig.fused``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np
import warp as wp

from .mlp import MLPWeights

CPU_SHARED_LIMIT = 256 * 1024
"""The arena of a CPU tile block (Warp's ``WP_MAX_CPU_SHARED``) [bytes]; beyond it the kernel aborts."""
MODES = ("forward", "dual", "vjp")


def required_shared(kernel, block_dim: int) -> int:
    """Shared memory one block of ``kernel`` takes [bytes], as Warp's code generator counts it
    (every tile expression gets its own storage, live or not; the same count for CUDA and the CPU
    arena). Runs the Python code generation only, no compiler."""
    from warp._src import context  # Warp exposes this count only through its module builder

    module = kernel.module
    options = module.resolve_options(wp.config, block_dim=block_dim) | {"output_arch": None, "block_dim": block_dim}
    context.ModuleBuilder(module, options, target="cpu")
    return int(kernel.adj.get_total_required_shared())


def shared_limit(device) -> int:
    """The shared memory a tile block may take on ``device`` [bytes]."""
    device = wp.get_device(device)
    return device.max_shared_memory_per_block if device.is_cuda else CPU_SHARED_LIMIT


def _padded(n: int, multiple: int) -> int:
    return -(-n // multiple) * multiple


@dataclasses.dataclass(frozen=True)
class FusedShape:
    """Tile sizes of the fused kernels; every width is padded to a multiple of ``chunk``
    except the input's, padded to 16."""

    rows: int = 64
    """Points per block."""
    chunk: int = 64
    """Output columns per tile product."""
    block_dim: int = 256
    """Threads per block."""

    def __post_init__(self):
        for name in ("rows", "chunk"):
            v = getattr(self, name)
            if v < 8 or v % 8:
                raise ValueError(f"FusedShape.{name} must be a multiple of 8 >= 8, got {v}")
        if self.block_dim < 1:
            raise ValueError(f"FusedShape.block_dim must be >= 1, got {self.block_dim}")

    @classmethod
    def parse(cls, text: str) -> FusedShape:
        """``"RxC/T"`` (rows per block, columns per product, threads per block), e.g. ``"64x64/256"``."""
        try:
            rc, threads = text.split("/")
            rows, chunk = rc.split("x")
            return cls(rows=int(rows), chunk=int(chunk), block_dim=int(threads))
        except ValueError as exc:
            raise ValueError(f"fused tile shape {text!r} is not RxC/T with valid sizes ({exc})") from exc

    def __str__(self) -> str:
        return f"{self.rows}x{self.chunk}/{self.block_dim}"

    def on(self, device) -> FusedShape:
        """This shape as launched on ``device``: one thread per block on the CPU, whose tile
        kernels run a block serially."""
        return self if wp.get_device(device).is_cuda else dataclasses.replace(self, block_dim=1)


@wp.func
def _tanh_half(x: float, b: float) -> wp.float16:
    return wp.float16(wp.tanh(x + b))


@wp.func
def _linear(x: float, b: float) -> float:
    return x + b


@wp.func
def _times_tanh_derivative_half(g: float, h: wp.float16) -> wp.float16:
    """``g * tanh'`` at the activation ``h = tanh(z)``: a tangent's or an adjoint's chunk."""
    hf = float(h)
    return wp.float16(g * (1.0 - hf * hf))


@functools.cache
def _chunk_funcs(hidden: int, k_out: int, rows: int, chunk: int):
    """The epilogues of a chunk's tile product for ``rows`` points, shared by the kernels (the
    products stay in the kernels' bodies, where cuBLASDx sees their shared tiles' alignment)."""
    if hidden % chunk or k_out % chunk:
        raise ValueError(f"hidden={hidden} and k_out={k_out} must be multiples of chunk={chunk}")

    @wp.func
    def bias_chunk(bias_in: wp.array[float], n0: int):
        return wp.tile_broadcast(wp.tile_load(bias_in, shape=(chunk,), offset=(n0,)), shape=(rows, chunk))

    @wp.func
    def forward_chunk(acc: Any, bias_in: wp.array[float], n0: int, a_out: Any):
        """``tanh(acc + b)`` into columns ``n0..`` of the float16 activations ``a_out``."""
        wp.tile_assign(a_out, wp.tile_map(_tanh_half, acc, bias_chunk(bias_in, n0)), offset=(0, n0))

    @wp.func
    def adjoint_chunk(acc: Any, a_in: Any, n0: int, g_out: Any):
        """``acc * tanh'`` at the activations ``a_in`` into columns ``n0..`` of ``g_out``."""
        h = wp.tile_view(a_in, offset=(0, n0), shape=(rows, chunk))
        wp.tile_assign(g_out, wp.tile_map(_times_tanh_derivative_half, acc, h), offset=(0, n0))

    return bias_chunk, forward_chunk, adjoint_chunk


@functools.cache
def fused_forward_kernel(k_in: int, hidden: int, k_out: int, rows: int, chunk: int):
    """The kernel for padded widths ``k_in -> hidden -> hidden -> k_out`` and tanh hidden layers."""
    bias_chunk, forward_chunk, _ = _chunk_funcs(hidden, k_out, rows, chunk)

    @wp.kernel(enable_backward=False, module="unique")
    def fused_mlp_forward(
        x_in: wp.array2d[wp.float16],
        w0_in: wp.array2d[wp.float16],
        b0_in: wp.array[float],
        w1_in: wp.array2d[wp.float16],
        b1_in: wp.array[float],
        w2_in: wp.array2d[wp.float16],
        b2_in: wp.array[float],
        # outputs
        y_out: wp.array2d[float],
    ):
        r0 = wp.tid() * rows
        a0 = wp.tile_load(x_in, shape=(rows, k_in), offset=(r0, 0), storage="shared")
        a1 = wp.tile_empty(shape=(rows, hidden), dtype=wp.float16, storage="shared")
        a2 = wp.tile_empty(shape=(rows, hidden), dtype=wp.float16, storage="shared")
        for n in range(hidden // chunk):
            acc = wp.tile_zeros(shape=(rows, chunk), dtype=float, storage="shared")
            wp.tile_matmul(a0, wp.tile_load(w0_in, shape=(k_in, chunk), offset=(0, n * chunk), storage="shared"), acc)
            forward_chunk(acc, b0_in, n * chunk, a1)
        for n in range(hidden // chunk):
            acc = wp.tile_zeros(shape=(rows, chunk), dtype=float, storage="shared")
            wp.tile_matmul(a1, wp.tile_load(w1_in, shape=(hidden, chunk), offset=(0, n * chunk), storage="shared"), acc)
            forward_chunk(acc, b1_in, n * chunk, a2)
        for n in range(k_out // chunk):
            acc = wp.tile_zeros(shape=(rows, chunk), dtype=float, storage="shared")
            wp.tile_matmul(a2, wp.tile_load(w2_in, shape=(hidden, chunk), offset=(0, n * chunk), storage="shared"), acc)
            wp.tile_store(y_out, wp.tile_map(_linear, acc, bias_chunk(b2_in, n * chunk)), offset=(r0, n * chunk))

    return fused_mlp_forward


@functools.cache
def fused_dual_kernel(k_in: int, hidden: int, k_out: int, rows: int, chunk: int):
    """The forward-mode kernel: ``y = net(x)`` and the tangent ``t_y = J(x) t`` for the same widths.

    The block's points and their tangents are stacked into one (2 rows, width) shared tile, so each
    tile product multiplies both by the weight at once, as the layer path's dual products do."""
    bias_chunk, _, _ = _chunk_funcs(hidden, k_out, rows, chunk)
    stacked = 2 * rows

    @wp.func
    def dual_chunk(acc: Any, bias_in: wp.array[float], n0: int, a_out: Any):
        """The chunk's activations and tangents from its stacked products, into ``a_out``."""
        h = wp.tile_map(_tanh_half, wp.tile_view(acc, offset=(0, 0), shape=(rows, chunk)), bias_chunk(bias_in, n0))
        wp.tile_assign(a_out, h, offset=(0, n0))
        h_s = wp.tile_view(a_out, offset=(0, n0), shape=(rows, chunk))
        t = wp.tile_map(_times_tanh_derivative_half, wp.tile_view(acc, offset=(rows, 0), shape=(rows, chunk)), h_s)
        wp.tile_assign(a_out, t, offset=(rows, n0))

    @wp.kernel(enable_backward=False, module="unique")
    def fused_mlp_dual(
        x_in: wp.array2d[wp.float16],
        t_in: wp.array2d[wp.float16],
        w0_in: wp.array2d[wp.float16],
        b0_in: wp.array[float],
        w1_in: wp.array2d[wp.float16],
        b1_in: wp.array[float],
        w2_in: wp.array2d[wp.float16],
        b2_in: wp.array[float],
        # outputs
        y_out: wp.array2d[float],
        ty_out: wp.array2d[float],
    ):
        r0 = wp.tid() * rows
        a0 = wp.tile_empty(shape=(stacked, k_in), dtype=wp.float16, storage="shared")
        wp.tile_assign(a0, wp.tile_load(x_in, shape=(rows, k_in), offset=(r0, 0)), offset=(0, 0))
        wp.tile_assign(a0, wp.tile_load(t_in, shape=(rows, k_in), offset=(r0, 0)), offset=(rows, 0))
        a1 = wp.tile_empty(shape=(stacked, hidden), dtype=wp.float16, storage="shared")
        a2 = wp.tile_empty(shape=(stacked, hidden), dtype=wp.float16, storage="shared")
        for n in range(hidden // chunk):
            acc = wp.tile_zeros(shape=(stacked, chunk), dtype=float, storage="shared")
            wp.tile_matmul(a0, wp.tile_load(w0_in, shape=(k_in, chunk), offset=(0, n * chunk), storage="shared"), acc)
            dual_chunk(acc, b0_in, n * chunk, a1)
        for n in range(hidden // chunk):
            acc = wp.tile_zeros(shape=(stacked, chunk), dtype=float, storage="shared")
            wp.tile_matmul(a1, wp.tile_load(w1_in, shape=(hidden, chunk), offset=(0, n * chunk), storage="shared"), acc)
            dual_chunk(acc, b1_in, n * chunk, a2)
        for n in range(k_out // chunk):
            acc = wp.tile_zeros(shape=(stacked, chunk), dtype=float, storage="shared")
            wp.tile_matmul(a2, wp.tile_load(w2_in, shape=(hidden, chunk), offset=(0, n * chunk), storage="shared"), acc)
            y = wp.tile_map(
                _linear, wp.tile_view(acc, offset=(0, 0), shape=(rows, chunk)), bias_chunk(b2_in, n * chunk)
            )
            wp.tile_store(y_out, y, offset=(r0, n * chunk))
            wp.tile_store(ty_out, wp.tile_view(acc, offset=(rows, 0), shape=(rows, chunk)), offset=(r0, n * chunk))

    return fused_mlp_dual


@functools.cache
def fused_vjp_kernel(k_in: int, hidden: int, k_out: int, rows: int, chunk: int):
    """The reverse-mode kernel: ``y = net(x)`` and ``g_x = g_y J(x)`` for the same widths. The
    forward activations stay in shared memory for the adjoint layers, which multiply by the
    untransposed weights."""
    bias_chunk, forward_chunk, adjoint_chunk = _chunk_funcs(hidden, k_out, rows, chunk)

    @wp.kernel(enable_backward=False, module="unique")
    def fused_mlp_vjp(
        x_in: wp.array2d[wp.float16],
        gy_in: wp.array2d[wp.float16],
        w0t_in: wp.array2d[wp.float16],
        b0_in: wp.array[float],
        w1t_in: wp.array2d[wp.float16],
        b1_in: wp.array[float],
        w2t_in: wp.array2d[wp.float16],
        b2_in: wp.array[float],
        w1_in: wp.array2d[wp.float16],
        w2_in: wp.array2d[wp.float16],
        w0_in: wp.array2d[wp.float16],
        # outputs
        y_out: wp.array2d[float],
        gx_out: wp.array2d[float],
    ):
        r0 = wp.tid() * rows
        a0 = wp.tile_load(x_in, shape=(rows, k_in), offset=(r0, 0), storage="shared")
        a1 = wp.tile_empty(shape=(rows, hidden), dtype=wp.float16, storage="shared")
        a2 = wp.tile_empty(shape=(rows, hidden), dtype=wp.float16, storage="shared")
        g1 = wp.tile_empty(shape=(rows, hidden), dtype=wp.float16, storage="shared")
        g2 = wp.tile_empty(shape=(rows, hidden), dtype=wp.float16, storage="shared")
        for n in range(hidden // chunk):
            acc = wp.tile_zeros(shape=(rows, chunk), dtype=float, storage="shared")
            wp.tile_matmul(a0, wp.tile_load(w0t_in, shape=(k_in, chunk), offset=(0, n * chunk), storage="shared"), acc)
            forward_chunk(acc, b0_in, n * chunk, a1)
        for n in range(hidden // chunk):
            acc = wp.tile_zeros(shape=(rows, chunk), dtype=float, storage="shared")
            wp.tile_matmul(
                a1, wp.tile_load(w1t_in, shape=(hidden, chunk), offset=(0, n * chunk), storage="shared"), acc
            )
            forward_chunk(acc, b1_in, n * chunk, a2)
        for n in range(k_out // chunk):
            acc = wp.tile_zeros(shape=(rows, chunk), dtype=float, storage="shared")
            wp.tile_matmul(
                a2, wp.tile_load(w2t_in, shape=(hidden, chunk), offset=(0, n * chunk), storage="shared"), acc
            )
            wp.tile_store(y_out, wp.tile_map(_linear, acc, bias_chunk(b2_in, n * chunk)), offset=(r0, n * chunk))
        gy = wp.tile_load(gy_in, shape=(rows, k_out), offset=(r0, 0), storage="shared")
        for n in range(hidden // chunk):
            acc = wp.tile_zeros(shape=(rows, chunk), dtype=float, storage="shared")
            wp.tile_matmul(gy, wp.tile_load(w2_in, shape=(k_out, chunk), offset=(0, n * chunk), storage="shared"), acc)
            adjoint_chunk(acc, a2, n * chunk, g2)
        for n in range(hidden // chunk):
            acc = wp.tile_zeros(shape=(rows, chunk), dtype=float, storage="shared")
            wp.tile_matmul(g2, wp.tile_load(w1_in, shape=(hidden, chunk), offset=(0, n * chunk), storage="shared"), acc)
            adjoint_chunk(acc, a1, n * chunk, g1)
        gx = wp.tile_zeros(shape=(rows, k_in), dtype=float, storage="shared")
        wp.tile_matmul(g1, wp.tile_load(w0_in, shape=(hidden, k_in), storage="shared"), gx)
        wp.tile_store(gx_out, gx, offset=(r0, 0))

    return fused_mlp_vjp


class FusedMLP:
    """One ``in -> hidden -> hidden -> out`` tanh MLP (of :func:`~.mlp.mlp_weights_from_torch`)
    packed for :func:`fused_forward_kernel`: transposed float16 weights, zero-padded widths.

    Args:
        net: The network; two hidden layers of one width, tanh.
        shape: Tile sizes.
    """

    def __init__(self, net: MLPWeights, shape: FusedShape = FusedShape()):
        if len(net.layers) != 3 or net.dims[1] != net.dims[2] or net.activation != "tanh":
            raise ValueError(f"FusedMLP takes in -> h -> h -> out tanh networks, got dims {net.dims} "
                             f"with {net.activation!r}")  # fmt: skip
        self.shape = shape
        self.dims = net.dims
        c = shape.chunk
        self.k_in = _padded(net.dims[0], 16)
        self.hidden = _padded(net.dims[1], c)
        self.k_out = _padded(net.dims[3], c)
        widths = (self.k_in, self.hidden, self.hidden, self.k_out)
        device = net.in_mean.device
        self.weights, untransposed = [], []
        for i, layer in enumerate(net.layers):
            wt = np.zeros((widths[i], widths[i + 1]), np.float16)
            w = layer.weight.numpy()
            wt[: w.shape[1], : w.shape[0]] = w.T
            b = np.zeros(widths[i + 1], np.float32)
            b[: w.shape[0]] = layer.bias.numpy()
            self.weights += [wp.array(wt, dtype=wp.float16, device=device), wp.array(b, dtype=float, device=device)]
            untransposed.append(wp.array(np.ascontiguousarray(wt.T), dtype=wp.float16, device=device))
        # the adjoint layers' operands, in the order the vjp kernel takes them
        self.adjoint_weights = [untransposed[1], untransposed[2], untransposed[0]]
        self.kernel = fused_forward_kernel(self.k_in, self.hidden, self.k_out, shape.rows, c)
        self.dual_kernel = fused_dual_kernel(self.k_in, self.hidden, self.k_out, shape.rows, c)
        self.vjp_kernel = fused_vjp_kernel(self.k_in, self.hidden, self.k_out, shape.rows, c)
        self.device = device
        self._shared = {}  # mode -> bytes (shared_bytes)

    def shared_bytes(self, mode: str = "forward") -> int:
        """Shared memory of one block of ``mode`` (``"forward"``, ``"dual"`` or ``"vjp"``) [bytes]
        (:func:`required_shared`)."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if mode not in self._shared:
            kernel = {"forward": self.kernel, "dual": self.dual_kernel, "vjp": self.vjp_kernel}[mode]
            self._shared[mode] = required_shared(kernel, self.shape.block_dim)
        return self._shared[mode]

    def fits(self, mode: str) -> bool:
        """Whether a block of ``mode`` fits the shared memory of this network's device."""
        return self.shared_bytes(mode) <= shared_limit(self.device)

    def check_fits(self, *modes: str) -> None:
        """Raise a ValueError naming the shape unless every one of ``modes`` fits (:meth:`fits`);
        a CPU block over its arena would abort the process, a CUDA one fail to launch."""
        for mode in modes:
            if not self.fits(mode):
                raise ValueError(
                    f"fused tile shape {self.shape} for {self.dims} takes {self.shared_bytes(mode)} bytes of shared "
                    f"memory in {mode} mode, over {shared_limit(self.device)} on {self.device}: use fewer rows or "
                    f"columns per block (e.g. 32x32/128)"
                )

    def padded_rows(self, points: int) -> int:
        """Rows of the input and output arrays for ``points`` points (a whole number of blocks)."""
        return _padded(points, self.shape.rows)

    def _half_rows(self, a: np.ndarray, cols: int, width: int, what: str) -> wp.array2d[wp.float16]:
        """``a`` (P, cols) as a zero-padded (rows, width) float16 array on the device."""
        a = np.asarray(a)
        if a.ndim != 2 or a.shape[1] != cols:
            raise ValueError(f"{what} must have shape (P, {cols}), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{what} hold NaN or inf")
        out = np.zeros((self.padded_rows(len(a)), width), np.float16)
        out[: len(a), :cols] = a
        return wp.array(out, dtype=wp.float16, device=self.device)

    def inputs(self, x: np.ndarray) -> wp.array2d[wp.float16]:
        """Standardised inputs ``x`` (P, in) as the kernel's zero-padded float16 array."""
        return self._half_rows(x, self.dims[0], self.k_in, "inputs")

    def output(self, points: int) -> wp.array2d[float]:
        """An output array for ``points`` points (padded rows and columns)."""
        return wp.zeros((self.padded_rows(points), self.k_out), dtype=float, device=self.device)

    def _check(self, x, *outputs) -> None:
        rows = self.shape.rows
        if x.shape[1] != self.k_in or x.shape[0] % rows or x.dtype != wp.float16:
            raise ValueError(f"x must be float16 (k*{rows}, {self.k_in}), got {x.dtype.__name__} {x.shape}")
        for y in outputs:
            if y.shape != (x.shape[0], self.k_out):
                raise ValueError(f"y must have shape {(x.shape[0], self.k_out)}, got {y.shape}")

    def forward(self, x: wp.array2d[wp.float16], y: wp.array2d[float]) -> None:
        """``y = net(x)`` on the padded arrays of :meth:`inputs` and :meth:`output`."""
        self._check(x, y)
        self.check_fits("forward")
        wp.launch_tiled(self.kernel, dim=(x.shape[0] // self.shape.rows,), inputs=[x, *self.weights], outputs=[y],
                        block_dim=self.shape.block_dim, device=self.device)  # fmt: skip

    def dual(self, x: wp.array2d[wp.float16], t: wp.array2d[wp.float16], y: wp.array2d[float],
             ty: wp.array2d[float]) -> None:  # fmt: skip
        """``y = net(x)`` and ``ty = J(x) t`` (forward mode) on padded arrays."""
        self._check(x, y, ty)
        self.check_fits("dual")
        if t.shape != x.shape or t.dtype != wp.float16:
            raise ValueError(f"t must be float16 {x.shape}, got {t.dtype.__name__} {t.shape}")
        wp.launch_tiled(self.dual_kernel, dim=(x.shape[0] // self.shape.rows,), inputs=[x, t, *self.weights],
                        outputs=[y, ty], block_dim=self.shape.block_dim, device=self.device)  # fmt: skip

    def seeds(self, gy: np.ndarray) -> wp.array2d[wp.float16]:
        """Output adjoints ``gy`` (P, out) as the kernel's zero-padded float16 array."""
        return self._half_rows(gy, self.dims[-1], self.k_out, "seeds")

    def vjp(self, x: wp.array2d[wp.float16], gy: wp.array2d[wp.float16], y: wp.array2d[float],
            gx: wp.array2d[float]) -> None:  # fmt: skip
        """``y = net(x)`` and ``gx = gy J(x)`` (reverse mode); ``gx`` is (rows, padded inputs)."""
        self._check(x, y)
        self.check_fits("vjp")
        if gy.shape != (x.shape[0], self.k_out) or gy.dtype != wp.float16:
            raise ValueError(f"gy must be float16 {(x.shape[0], self.k_out)}, got {gy.dtype.__name__} {gy.shape}")
        if gx.shape != x.shape or gx.dtype != wp.float32:
            raise ValueError(f"gx must be float32 {x.shape}, got {gx.dtype.__name__} {gx.shape}")
        wp.launch_tiled(self.vjp_kernel, dim=(x.shape[0] // self.shape.rows,),
                        inputs=[x, gy, *self.weights, *self.adjoint_weights], outputs=[y, gx],
                        block_dim=self.shape.block_dim, device=self.device)  # fmt: skip


def _weights64(net: MLPWeights) -> list[np.ndarray]:
    return [layer.weight.numpy().astype(np.float64) for layer in net.layers]


def _activations(net: MLPWeights, x: np.ndarray) -> list[np.ndarray]:
    """The input and every layer's output (tanh hidden, linear last) in float64."""
    hs = [np.asarray(x, np.float64)]
    for i, (w, layer) in enumerate(zip(_weights64(net), net.layers, strict=True)):
        h = hs[-1] @ w.T + layer.bias.numpy()
        hs.append(np.tanh(h) if i < len(net.layers) - 1 else h)
    return hs


def forward_reference(net: MLPWeights, x: np.ndarray) -> np.ndarray:
    """The network on ``x`` in float64 NumPy (the tests' and the benchmark's reference, as below)."""
    return _activations(net, x)[-1]


def dual_reference(net: MLPWeights, x: np.ndarray, t: np.ndarray):
    """The network on ``x`` and its tangent ``J(x) t`` in float64 NumPy."""
    hs, th = _activations(net, x), np.asarray(t, np.float64)
    for i, w in enumerate(_weights64(net)):
        th = th @ w.T
        if i < len(net.layers) - 1:
            th = th * (1.0 - hs[i + 1] ** 2)
    return hs[-1], th


def vjp_reference(net: MLPWeights, x: np.ndarray, gy: np.ndarray):
    """The network on ``x`` and the vector-Jacobian product ``gy J(x)`` in float64 NumPy."""
    hs, g = _activations(net, x), np.asarray(gy, np.float64)
    for i, w in reversed(list(enumerate(_weights64(net)))):
        g = g @ w
        if i > 0:
            g = g * (1.0 - hs[i] ** 2)
    return hs[-1], g
