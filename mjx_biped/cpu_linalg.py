"""LAPACK-free Cholesky factorisation and triangular solves for XLA:CPU.

Why: on the CPU, JAX lowers ``cholesky`` and ``triangular_solve`` to jaxlib's LAPACK custom calls
(``lapack_spotrf_ffi``, ``lapack_strsm_ffi``). jaxlib 0.10 runs a batched call by splitting its
batch over XLA's intra-op thread pool and blocking the calling pool worker until the pieces are
done (``ParallelBatchMap`` -> ``absl::BlockingCounter::Wait``). When every worker is inside such
a call, nothing is left to run the pieces and the process waits forever at 0 % CPU. MJX's Newton
solver factorises every world's Hessian (and its mass matrix) in such a batched call, so a vmapped
rollout on a 2-core machine wedges at random (issue 13; ``scripts/evidence/cpu_hang_stress.py`` shows it).

Fix: :func:`install` registers, for the CPU platform only, lowerings of the two primitives written
in plain ``jax.numpy`` (unrolled over the static matrix size, vectorised over the batch). They
compile to ordinary XLA loops and fusions inside the program: no custom call, no kernel that
blocks a pool worker while it waits for other pool work, so no such deadlock can form. The
matrices here are small (nv x nv, nv = 12-15), where this is as fast as LAPACK. GPU lowerings are
untouched. ``tests/test_cpu_linalg.py`` checks the results against LAPACK and that a compiled
rollout holds no LAPACK call.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax
from jax.interpreters import mlir
from jax.lax import linalg as lax_linalg


def cholesky(a: jnp.ndarray) -> jnp.ndarray:
    """Lower Cholesky factor of each (..., n, n) symmetric positive-definite matrix (upper triangle 0).

    Column by column (left-looking). A matrix that is not positive definite comes back all NaN,
    as from JAX's LAPACK path.
    """
    n = a.shape[-1]
    out = jnp.zeros_like(a)
    for j in range(n):
        # s_i = a_ij - sum_k<j L_ik L_jk, for rows i >= j
        s = a[..., j:, j] - jnp.einsum("...ik,...k->...i", out[..., j:, :j], out[..., j, :j],
                                       precision=lax.Precision.HIGHEST)
        d = jnp.sqrt(s[..., :1])
        out = out.at[..., j:, j].set(jnp.concatenate([d, s[..., 1:] / d], axis=-1))
    ok = jnp.all(jnp.diagonal(out, axis1=-2, axis2=-1) > 0, axis=-1)
    return jnp.where(ok[..., None, None], out, jnp.nan)


def _lower_left_solve(a: jnp.ndarray, b: jnp.ndarray, unit_diagonal: bool) -> jnp.ndarray:
    """X with A X = B for lower-triangular A (..., n, n) and B (..., n, m): forward substitution."""
    n = a.shape[-1]
    rows = []
    for i in range(n):
        r = b[..., i, :]
        if i:
            r = r - jnp.einsum("...k,...km->...m", a[..., i, :i], jnp.stack(rows, axis=-2),
                               precision=lax.Precision.HIGHEST)
        rows.append(r if unit_diagonal else r / a[..., i, i, None])
    return jnp.stack(rows, axis=-2)


def triangular_solve(a: jnp.ndarray, b: jnp.ndarray, *, left_side: bool, lower: bool, transpose_a: bool,
                     conjugate_a: bool, unit_diagonal: bool) -> jnp.ndarray:
    """``lax.linalg.triangular_solve`` (same arguments): op(A) X = B if ``left_side``, else X op(A) = B."""
    if transpose_a:
        a = jnp.swapaxes(jnp.conj(a) if conjugate_a else a, -1, -2)
        lower = not lower
    elif conjugate_a:
        a = jnp.conj(a)
    if not left_side:  # X A = B  <=>  A^T X^T = B^T
        a, b, lower = jnp.swapaxes(a, -1, -2), jnp.swapaxes(b, -1, -2), not lower
    if not lower:  # reversing rows and columns turns an upper-triangular system into a lower one
        a, b = jnp.flip(a, (-1, -2)), jnp.flip(b, -2)
    x = _lower_left_solve(a, b, unit_diagonal)
    if not lower:
        x = jnp.flip(x, -2)
    return x if left_side else jnp.swapaxes(x, -1, -2)


def install() -> None:
    """Lower ``cholesky`` and ``triangular_solve`` on the CPU with the functions above (process-wide,
    like XLA flags; call before the first compilation)."""
    mlir.register_lowering(lax_linalg.cholesky_p, mlir.lower_fun(cholesky, multiple_results=False),
                           platform="cpu")
    mlir.register_lowering(lax_linalg.triangular_solve_p,
                           mlir.lower_fun(triangular_solve, multiple_results=False), platform="cpu")
