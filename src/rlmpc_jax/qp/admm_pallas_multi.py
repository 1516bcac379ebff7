"""The Pallas ADMM kernel of `admm_pallas` with several robots a program.

`solve_admm_pallas_multi` runs the kernel of `admm_pallas` (the same preparation: Ruiz scaling,
ρ, K⁻¹, K⁻¹ḡ and the scaled start of `_scaling`; the same loop body with the friction pyramid
applied per foot, no C matrix; the same unscaling and residuals) in another `KernelLayout`:

  * R robots a program, grid=(ceil(B/R),): every kernel tensor has a leading (R,) robot axis,
    K⁻¹ tiles (R, g, g'), vectors (R, g). The batch is padded to a multiple of R with idle
    robots (K⁻¹ = 0, start 0, l = u = 0) whose iterates stay zero; they are cut off after.
  * Lane groups without padding: the feet are split into the binary digits of their number
    (horizon 10: 40 feet = 32 + 8 lanes; Triton needs power-of-two shapes), and K⁻¹ into
    9·G² tiles for G groups (dense; symmetric=True: the 3G(3G+1)/2 upper ones): 14 400 values a
    robot at horizon 10 (8 832 symmetric), where the one-robot kernel's 64-lane blocks hold
    36 864 (24 576).
  * K⁻¹ is re-read every iteration, one tile at a time where the products use it, with
    eviction_policy="evict_last", from the program's own R robots' tiles, which `block_sizes`
    keeps within what one block may own of the SM's on-chip memory; the iterates and the
    per-row constants stay in registers.

Shapes: per lane group p of width g_p, K⁻¹ tiles (B, pairs, g_p, g_q) per group pair, K⁻¹ḡ and D
(B, 3, g_p), E, ρ, l̄, ū stacked as (B, 4, 5, g_p), x (B, 3, g_p), z and y (B, 5, g_p); a program
sees (R, ...) blocks of these (R = 1: the axis squeezed).

Why K⁻¹ streams from the cache rather than being held (reasoning, not measured). On an H100 an
SM has 64K 32-bit registers (256 KB) and 256 KB of SRAM shared by the L1 cache and shared memory
(at most 228 KiB of it shared memory, 227 KiB to one block). Pallas's Triton backend has no
shared-memory scratch (its lowering refuses scratch operands: "scratch memory not implemented in
the Triton backend"), so a Pallas/Triton kernel cannot put K⁻¹ in shared memory itself; Triton
keeps every tensor in registers and ptxas spills what does not fit to local memory, cached in
the same L1. Registers cannot hold several robots' K⁻¹: the one-robot kernel's own K⁻¹ already
takes 72 of its 128 registers a thread and it spills (`admm_pallas`). So here only the vectors
are held, and the K⁻¹ tiles of the program's R robots, R·57.6 KB at horizon 10 in float32, are
sized to fit the per-block shared-memory bound: after the first iteration their reads should
hit L1 and never go to HBM (the XLA path reads all of K⁻¹ from HBM every iteration).

`block_sizes` derives R and num_warps from the budget (named defaults: the H100's; the solver
asks the CUDA driver for the card's with `device_budget`, falling back to the H100's):
  on chip a program: R·(K⁻¹ tile bytes + the staged vectors) ≤ shared_memory_per_block, the
    staged vectors being the products' inputs that Triton converts between the row and column
    layouts through shared memory every iteration (3 a robot, 6 symmetric);
  registers a thread ≤ min(max_registers_per_thread, registers_per_sm / threads), estimated as
    ceil(R·39·L·w·rep / T) for the 39 vectors a robot (13 iterates, 26 constants; L lanes,
    w 32-bit words a value, T threads) + ceil(R·g²·w / T) for the tile being multiplied
    (g the widest group) + 24 (addresses, loop counter, temporaries: a guess). rep is how many
    lanes of a warp share each vector value: Triton's blocked layout for a (.., g, g) tile gives
    a thread 16 bytes along its last axis, so min(32, g·bytes/16) lanes span a row and each
    (.., g) vector, a slice of that layout, is replicated over them. The same estimate for the
    one-robot layout (64 lanes, 512 threads) gives the 78 vector registers its offline compile
    showed (`admm_pallas`).
R is the largest power of two (a tensor axis) within both, and num_warps the most warps (of 4,
8, 16, 32) that keep its registers within the bound; the solver also caps R at the batch's next
power of two. H100 defaults, horizon 10, float32: R = 4, lanes (32, 8), 8 warps, 232 320 B on
chip (57 600 B of K⁻¹ and 480 B staged a robot), ~235 registers a thread (symmetric: R = 4,
145 152 B). At horizon 10 both bounds allow 4: the estimate leaves little room, and a spill
would compete with K⁻¹ for L1.

Verified: in the Pallas interpreter on the CPU (tests/test_admm_pallas.py), where the kernel's
iterates equal `solve_admm`'s on random friction QPs and on QPs recorded from the MuJoCo control
loop, with batch sizes that are not a multiple of R. Not verified here (no GPU on the development
machine): that Triton lowers this layout, its registers and spills, that L1 keeps the tiles, and
its speed; `python -m rlmpc_jax.bench.qp solvers=inverse,pallas,pallas_multi` times it beside the
XLA path and the one-robot kernel and reports each kernel's largest deviation from XLA.
"""
from __future__ import annotations

import ctypes
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from rlmpc_jax.qp.admm import ADMMSettings, ADMMWarmStart
from rlmpc_jax.qp.admm_pallas import COMPONENTS, KernelLayout, _next_pow2, k_values, solve_batched
from rlmpc_jax.qp.dense import DenseQP

VECTORS_PER_ROBOT = 39    # held: x (3), z, y (5 each); K⁻¹ḡ, D (3 each), E, ρ, l̄, ū (5 each)
RESERVED_REGISTERS = 24   # a thread's addresses, loop counter and temporaries (a guess)
WARPS = (32, 16, 8, 4)    # num_warps tried, most first
MAX_HORIZON = 4096        # how far the refusal's allowed range is searched


class DeviceBudget(NamedTuple):
    """On-chip limits of a GPU that `block_sizes` divides between robots.

    shared_memory_per_block: bytes one block may own of the SM's shared memory (opt-in maximum).
    shared_memory_per_sm: bytes of shared memory an SM has.
    registers_per_sm: 32-bit registers an SM has.
    max_registers_per_thread: the most registers ptxas gives one thread.
    source: where the numbers come from (a device query, or the H100 defaults and why).
    """

    shared_memory_per_block: int
    shared_memory_per_sm: int
    registers_per_sm: int
    max_registers_per_thread: int = 255
    source: str = "NVIDIA H100 (named defaults)"

    def limits(self) -> dict:
        """The numbers as `block_sizes` keywords."""
        return {k: v for k, v in self._asdict().items() if k != "source"}


# NVIDIA H100 (SXM, sm_90): 228 KiB shared memory per SM, 227 KiB to one block, 64K registers.
H100 = DeviceBudget(227 * 1024, 228 * 1024, 64 * 1024)

# CUdevice_attribute values of the CUDA driver API (cuda.h).
_CU_ATTRIBUTES = {"shared_memory_per_block": 97,   # MAX_SHARED_MEMORY_PER_BLOCK_OPTIN
                  "shared_memory_per_sm": 81,      # MAX_SHARED_MEMORY_PER_MULTIPROCESSOR
                  "registers_per_sm": 82}          # MAX_REGISTERS_PER_MULTIPROCESSOR


def _query_cuda(ordinal: int) -> dict:
    """The _CU_ATTRIBUTES of CUDA device `ordinal` from the driver (libcuda), or OSError."""
    cuda = ctypes.CDLL("libcuda.so.1")
    handle, value = ctypes.c_int(), ctypes.c_int()

    def check(status, call):
        if status != 0:
            raise OSError(f"{call} returned CUDA error {status}")

    check(cuda.cuInit(0), "cuInit")
    check(cuda.cuDeviceGet(ctypes.byref(handle), ordinal), "cuDeviceGet")
    values = {}
    for name, attribute in _CU_ATTRIBUTES.items():
        check(cuda.cuDeviceGetAttribute(ctypes.byref(value), attribute, handle),
              "cuDeviceGetAttribute")
        values[name] = value.value
    return values


@functools.lru_cache(maxsize=None)
def _device_budget(platform: str, ordinal: int, kind: str) -> DeviceBudget:
    if platform != "gpu":
        return H100._replace(source=f"NVIDIA H100 defaults (the device is a {platform})")
    try:
        return DeviceBudget(**_query_cuda(ordinal), source=f"queried from the driver: {kind}")
    except (OSError, AttributeError) as err:  # no libcuda (e.g. ROCm), or a failed call
        return H100._replace(source=f"NVIDIA H100 defaults (device query failed: {err})")


def device_budget(device=None) -> DeviceBudget:
    """The on-chip limits of `device` (default: JAX's first), from the CUDA driver when it is a
    CUDA GPU, else the H100 defaults (`H100`); `source` says which."""
    device = device or jax.devices()[0]
    ordinal = getattr(device, "local_hardware_id", None)
    return _device_budget(device.platform, 0 if ordinal is None else int(ordinal),
                          str(getattr(device, "device_kind", "")))


def lane_groups(feet: int) -> tuple[int, ...]:
    """The binary digits of feet, largest first: power-of-two lane groups with no padding
    (40 -> (32, 8); 12 -> (8, 4); 32 -> (32,))."""
    return tuple(1 << b for b in range(feet.bit_length() - 1, -1, -1) if feet >> b & 1)


class BlockSizes(NamedTuple):
    """What `block_sizes` chose.

    robots_per_program: R, robots a program solves (a power of two).
    lanes: the lane groups of the feet (`lane_groups`).
    num_warps: Triton warps a program (32·num_warps threads).
    bytes_on_chip: a program's K⁻¹ tiles and staged vectors, within shared_memory_per_block.
    registers_per_thread: the register estimate (module docstring) at num_warps.
    programs_per_sm: programs an SM holds at once by that estimate and shared_memory_per_sm.
    """

    robots_per_program: int
    lanes: tuple[int, ...]
    num_warps: int
    bytes_on_chip: int
    registers_per_thread: int
    programs_per_sm: int


def _fit(robots: int, lanes, dtype_bytes: int, symmetric: bool, limits: dict):
    """(num_warps, registers a thread, bytes on chip) of R = robots, or (None, why) if over."""
    L, widest = sum(lanes), max(lanes)
    staged = COMPONENTS * (2 if symmetric else 1) * L
    on_chip = robots * (k_values(lanes, symmetric) + staged) * dtype_bytes
    if on_chip > limits["shared_memory_per_block"]:
        return None, (f"{on_chip} B of K⁻¹ tiles and staged vectors, over "
                      f"shared_memory_per_block={limits['shared_memory_per_block']}")
    words = -(-dtype_bytes // 4)
    replication = max(1, min(32, widest * dtype_bytes // 16))
    needs = []
    for warps in WARPS:
        threads = 32 * warps
        registers = (-(-robots * VECTORS_PER_ROBOT * L * words * replication // threads)
                     + -(-robots * widest * widest * words // threads) + RESERVED_REGISTERS)
        allowed = min(limits["max_registers_per_thread"], limits["registers_per_sm"] // threads)
        if registers <= allowed:
            return (warps, registers, on_chip), None
        needs.append(f"{registers} at {warps} warps (allowed {allowed})")
    return None, f"registers a thread {', '.join(needs)}"


def block_sizes(horizon: int, dtype_bytes: int = 4, *,
                shared_memory_per_block: int = H100.shared_memory_per_block,
                shared_memory_per_sm: int = H100.shared_memory_per_sm,
                registers_per_sm: int = H100.registers_per_sm,
                max_registers_per_thread: int = H100.max_registers_per_thread,
                symmetric: bool = False, legs: int = 4) -> BlockSizes:
    """Robots a program and warps for the several-robot kernel, from the on-chip budget.

    Args:
      horizon: MPC steps; the QP has legs·horizon feet (3 variables, 5 pyramid rows each).
      dtype_bytes: bytes a value (4: float32).
      shared_memory_per_block, shared_memory_per_sm, registers_per_sm, max_registers_per_thread:
        the card's limits (defaults: the H100's; `device_budget().limits()` gives a card's).
      symmetric: the kernel stores only the upper K⁻¹ tiles.
      legs: feet a step (the MPC's 4).
    Returns:
      BlockSizes: the largest power-of-two R within both bounds of the module docstring.
    Raises:
      ValueError (one line) on an argument out of range, or when not even one robot fits, naming
      the horizons that do fit this budget.
    """
    limits = {"shared_memory_per_block": shared_memory_per_block,
              "shared_memory_per_sm": shared_memory_per_sm, "registers_per_sm": registers_per_sm,
              "max_registers_per_thread": max_registers_per_thread}
    checks = {"horizon": horizon, "legs": legs, **limits}
    for name, value in checks.items():
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"block_sizes: {name}={value!r} must be an integer >= 1")
    if dtype_bytes not in (2, 4, 8):
        raise ValueError(f"block_sizes: dtype_bytes={dtype_bytes!r} must be one of 2, 4, 8")

    def fit(robots, h):
        return _fit(robots, lane_groups(legs * h), dtype_bytes, bool(symmetric), limits)

    one, why = fit(1, horizon)
    if one is None:
        longest = 0
        while longest < MAX_HORIZON and fit(1, longest + 1)[0] is not None:
            longest += 1
        allowed = f"horizon 1..{longest}" if longest else "no horizon"
        raise ValueError(f"block_sizes: horizon={horizon} does not fit one robot on chip ({why}); "
                         f"allowed: {allowed} for dtype_bytes={dtype_bytes}, legs={legs}, "
                         f"symmetric={bool(symmetric)} and this budget")
    robots = 1
    while (bigger := fit(2 * robots, horizon)[0]) is not None:
        robots, one = 2 * robots, bigger
    warps, registers, on_chip = one
    programs = min(shared_memory_per_sm // on_chip, registers_per_sm // (32 * warps * registers))
    return BlockSizes(robots, lane_groups(legs * horizon), warps, on_chip, registers,
                      max(1, programs))


def solve_admm_pallas_multi(qp: DenseQP, mu: float, settings: ADMMSettings | None = None,
                            warm_start: ADMMWarmStart | None = None, interpret: bool = False, *,
                            iters: int | None = None, robots_per_program: int | None = None,
                            num_warps: int | None = None, symmetric: bool = False,
                            reload_k: bool = True, budget: DeviceBudget | None = None):
    """`solve_admm` for friction-pyramid QPs, several robots a Pallas program.

    Args:
      qp, mu, settings, warm_start, interpret, iters: as `admm_pallas.solve_admm_pallas`
        (H (B, n, n), g (B, n), l, u (B, m), C the friction matrix (m, n) or (B, m, n); or
        unbatched).
      robots_per_program: R (a power of two); None: `block_sizes`', capped at the next power of
        two of B.
      num_warps: Triton warps a program; None: `block_sizes`'.
      symmetric: store only the upper K⁻¹ tiles (fewer bytes on chip, more reductions).
      reload_k: re-read K⁻¹ every iteration (the design, module docstring); False loads it once
        before the loop (Triton then keeps it in registers, spilling what does not fit).
      budget: the on-chip limits; None: `device_budget()` (the H100's off a CUDA GPU).
    Returns:
      x (B, n) and ADMMInfo, as `solve_admm` (same iterates up to float rounding).
    Raises:
      ValueError as `solve_admm_pallas`, and when `block_sizes` finds no robot fits on chip.
    """
    limits = (budget or device_budget()).limits()

    def layout_for(feet: int, batch: int, dtype) -> KernelLayout:
        legs = 4 if feet % 4 == 0 else 1
        sizes = block_sizes(feet // legs, jnp.dtype(dtype).itemsize,
                            symmetric=bool(symmetric), legs=legs, **limits)
        robots = robots_per_program or min(sizes.robots_per_program, _next_pow2(batch))
        return KernelLayout(sizes.lanes, int(robots), int(num_warps or sizes.num_warps), 1,
                            bool(reload_k), bool(symmetric), "evict_last" if reload_k else None)

    return solve_batched(qp, mu, settings, warm_start, interpret, iters, layout_for,
                         "solve_admm_pallas_multi")
