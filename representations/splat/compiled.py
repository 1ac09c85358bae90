"""The compiled pair-list kernel (`pairs_kernel.c`): built on first use, cached, called through ctypes.

Convention: `kernel()` returns its functions by pair dtype, or None when it cannot be built (no C compiler, a
failed build, a read-only cache); the reason is warned about once, and `composite.build_pair_list` then
takes its pure-torch path. The library is plain C (no Python or torch headers, so it builds in about a
second with the system's `cc`, or `$CC`) and lives in `$OPENHYPE_KERNEL_CACHE`, else
`$XDG_CACHE_HOME/openhype/kernels`, else `~/.cache/openhype/kernels`, under a name hashed from its source
and flags: an edited kernel is rebuilt, and a build is written to a temporary file and renamed, so
processes building at once never load a half-written library. `OPENHYPE_PURE_TORCH=1` switches the
kernel off.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import torch

SOURCE = Path(__file__).with_name("pairs_kernel.c")
# -ffp-contract=off: no fused multiply-adds, so every operation rounds as the torch path's does
FLAGS = ("-O3", "-ffp-contract=off", "-fPIC", "-shared")
# the source is built once per pair type: (type, function name, exp of that type)
_VARIANTS = {torch.float32: ("float", "openhype_pairs_f32", "expf"),
             torch.float64: ("double", "openhype_pairs_f64", "exp")}
_state: dict[str, object] = {}


def cache_dir() -> Path:
    if os.environ.get("OPENHYPE_KERNEL_CACHE"):
        return Path(os.environ["OPENHYPE_KERNEL_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "openhype" / "kernels"


def _build(compiler: str, real: str, name: str, exp: str) -> Path:
    flags = (*FLAGS, f"-DPAIRS_REAL={real}", f"-DPAIRS_NAME={name}", f"-DPAIRS_EXP={exp}")
    digest = hashlib.sha256(SOURCE.read_bytes() + " ".join((compiler, *flags)).encode()).hexdigest()[:16]
    target = cache_dir() / f"{name}-{digest}.so"
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(handle)
    try:
        result = subprocess.run([compiler, *flags, "-o", temporary, str(SOURCE), "-lm"],
                                capture_output=True, text=True, timeout=120)
        if result.returncode != 0:
            raise RuntimeError(f"{compiler} failed: {result.stderr.strip()[-500:]}")
        os.replace(temporary, target)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)
    return target


def _load(path: Path, name: str) -> Callable[..., int]:
    function = getattr(ctypes.CDLL(str(path)), name)
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    function.restype = i64
    function.argtypes = [i64, ptr, ptr, ptr, ptr, i64, i64, i64] + [ptr] * 13
    return function


def kernel() -> dict[torch.dtype, Callable[..., int]] | None:
    """The kernel's functions by pair dtype, built on first use; None (warned once) when unavailable."""
    if "functions" in _state:
        return _state["functions"]  # type: ignore[return-value]
    functions, reason = None, None
    if os.environ.get("OPENHYPE_PURE_TORCH", "") not in ("", "0"):
        _state["functions"] = None  # switched off on purpose: no warning
        return None
    compiler = os.environ.get("CC") or "cc"
    if shutil.which(compiler) is None:
        reason = f"no C compiler ({compiler!r} is not on PATH; install one, e.g. `apt-get install gcc`)"
    else:
        try:
            functions = {dtype: _load(_build(compiler, *variant), variant[1]) for dtype, variant in _VARIANTS.items()}
        except (OSError, RuntimeError, subprocess.SubprocessError) as error:
            functions, reason = None, str(error)
    if functions is None:
        warnings.warn(f"openhype: the compiled compositor is unavailable ({reason}); the CPU rasteriser uses its "
                      "pure-torch path, which gives the same images more slowly", RuntimeWarning, stacklevel=2)
    _state["functions"] = functions
    return functions


def supports(dtype: torch.dtype) -> bool:
    return dtype in _VARIANTS


def pair_list(rank: torch.Tensor, pix0: torch.Tensor, count: torch.Tensor, coefficients: torch.Tensor,
              n_pixels: int, n_gauss: int, functions: dict[torch.dtype, Callable[..., int]]
              ) -> dict[str, torch.Tensor]:
    """The composited pairs of R rows (CPU tensors): rank (R,) int32, pix0 (R,) and count (R,) int64,
    coefficients (R, 4) [qa, qb, qc, opacity] in the pair dtype. Returns crow (H*W + 1,) and t_crow
    (n_gauss + 1,) int64, final_transmittance (H*W,), and per pair (P,): rank, pix (int32), alpha,
    transmittance, weight (pixel-major) and t_rank, t_pix (int32), t_weight, t_grad_vis, t_to_pm (int64)
    (Gaussian-major); the layout of `composite.build_pair_list`."""
    dtype = coefficients.dtype
    rank, pix0, count = rank.to(torch.int32).contiguous(), pix0.to(torch.int64).contiguous(), \
        count.to(torch.int64).contiguous()
    coefficients = coefficients.contiguous()
    capacity = int(count.sum()) if count.numel() else 0
    if n_pixels >= 2**31 or capacity >= 2**62:
        raise ValueError(f"image of {n_pixels} pixels is too large for the compiled compositor")
    per_pair = {"rank": torch.int32, "pix": torch.int32, "alpha": dtype, "transmittance": dtype, "weight": dtype,
                "t_rank": torch.int32, "t_pix": torch.int32, "t_weight": dtype, "t_grad_vis": dtype,
                "t_to_pm": torch.int64}
    out = {key: torch.empty(capacity, dtype=value) for key, value in per_pair.items()}
    crow = torch.empty(n_pixels + 1, dtype=torch.int64)
    t_crow = torch.empty(n_gauss + 1, dtype=torch.int64)
    final = torch.empty(n_pixels, dtype=dtype)
    pixel_major = (out[key].data_ptr() for key in ("rank", "pix", "alpha", "transmittance", "weight"))
    gaussian_major = (out[key].data_ptr() for key in ("t_rank", "t_pix", "t_weight", "t_grad_vis", "t_to_pm"))
    n_pairs = functions[dtype](rank.numel(), rank.data_ptr(), pix0.data_ptr(), count.data_ptr(),
                               coefficients.data_ptr(), n_pixels, n_gauss, capacity, crow.data_ptr(), *pixel_major,
                               t_crow.data_ptr(), *gaussian_major, final.data_ptr())
    if n_pairs < 0:
        raise MemoryError(f"the compiled compositor could not allocate its scratch memory ({capacity} pairs)")
    return {**{key: value[:n_pairs] for key, value in out.items()}, "crow": crow, "t_crow": t_crow,
            "final_transmittance": final}
