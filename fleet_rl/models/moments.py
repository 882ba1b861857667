"""Exact moment matching of SE-kernel GP predictions at Gaussian inputs (``docs/design.md``, "Moment matching").

For an input ``x ~ N(m, S)`` and "training" set ``X [n, D]`` with weights ``beta_e [n]``:

.. math::

    q_{e,j} = \\alpha_e^2 |S\\Lambda_e^{-1} + I|^{-1/2} \\exp(-\\tfrac12 \\nu_j^\\top (S + \\Lambda_e)^{-1} \\nu_j),
    \\quad \\mu_e = \\sum_j \\beta_{e,j} q_{e,j},
    \\quad S^{-1}\\mathrm{Cov}[x, \\Delta_e] = \\sum_j \\beta_{e,j} q_{e,j} (S + \\Lambda_e)^{-1} \\nu_j,

    \\mathrm{Cov}[\\Delta_a, \\Delta_b] = \\beta_a^\\top Q^{ab} \\beta_b - \\mu_a\\mu_b
        + \\delta_{ab}\\,(\\alpha_a^2 c_{ii} - \\mathrm{tr}(K_a^{-1} Q^{aa})),

with ``Q^{ab}`` as in the design. The same formulas serve the dynamics GP (``beta = c ∘ K^{-1}y``,
``K^{-1} -> (c c^T) ∘ K^{-1}`` for agent ``i``), its FITC-sparse variant (inducing inputs in place of
``X``) and the RBF policy (a deterministic GP: no ``K^{-1}`` term and no prior-variance term).

Only the ``E(E+1)/2`` distinct output pairs are formed, and the ``[n, n]`` matrices ``Q^{ab}``
live only inside :class:`_PairContraction`'s forward pass, which also forms the thin products its
backward pass needs: memory kept per rollout step is ``O(E^2 n D)``, not ``O(E^2 n^2)``.

References:
    M. P. Deisenroth. Efficient reinforcement learning using Gaussian processes. KIT, 2010.
    J. Quiñonero-Candela, C. E. Rasmussen, A. R. Figueiras-Vidal, R. Murray-Smith. Prediction
    at an uncertain input for Gaussian processes and relevance vector machines. ICASSP 2003.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import torch

from fleet_rl._checks import check_gaussian_batch
from fleet_rl.errors import NumericalError

__all__ = [
    "PredictiveTerms",
    "moment_match",
    "stack_terms",
    "q_block_elements",
    "MomentMatchingError",
]


class MomentMatchingError(NumericalError):
    """The input distribution or the result is not a valid Gaussian (NaN, inf, not PSD)."""


@dataclass
class PredictiveTerms:
    """What moment matching needs from a (possibly sparse, agent-weighted) SE-kernel GP.

    Every tensor may carry a leading problem dimension ``B`` (``inputs [B, n, D]``, ``beta
    [B, E, n]``, ...): the terms of ``B`` independent GPs of the same size, moment matched in one
    call with one input distribution each (:func:`stack_terms`). Unbatched terms serve every input
    distribution of a call.

    Attributes:
        inputs: ``[n, D]`` training (or inducing) inputs.
        beta: ``[E, n]`` weights (``c ∘ K^{-1} y`` for a dynamics GP, policy weights for an RBF policy).
        lengthscales: ``[E, D]``.
        signal_var: ``[E]`` alpha_e^2.
        k_inv: ``[E, n, n]`` weighted inverse (``(c c^T) ∘ K^{-1}``), or ``None`` for a deterministic
            GP (RBF policy): then neither the trace nor the prior-variance term is added.
        prior_scale: ``[E]`` ``C[i, i]`` (1 for a correlation matrix).
        noise_var: ``[E]`` noise added to the output variance when ``observation_noise`` is asked.
    """

    inputs: torch.Tensor
    beta: torch.Tensor
    lengthscales: torch.Tensor
    signal_var: torch.Tensor
    k_inv: torch.Tensor | None = None
    prior_scale: torch.Tensor | None = None
    noise_var: torch.Tensor | None = None

    def to(self, device: torch.device | str) -> PredictiveTerms:
        """The same terms on ``device`` (differentiable: gradients reach the original tensors)."""
        return PredictiveTerms(**{f: None if v is None else v.to(device) for f, v in self.__dict__.items()})


def pair_indices(e: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``E(E+1)/2`` output pairs ``(a, b)``, the ``E`` diagonal pairs first."""
    a = list(range(e))
    b = list(range(e))
    for i in range(e):
        for j in range(i + 1, e):
            a.append(i)
            b.append(j)
    return torch.tensor(a, device=device), torch.tensor(b, device=device)


def _first_of_pairs(x: torch.Tensor, pa: torch.Tensor) -> torch.Tensor:
    """``x[:, pa]`` for ``x [B, E, ...]`` and :func:`pair_indices`' ``pa [P]``: ``[B, P, ...]``.

    Under :func:`torch.compile`, by slices and expansions instead of an index tensor: their
    backward passes are slices and sums, where the indexed form's is a scatter-add, which torch
    2.13's inductor miscompiled on CPU for ``E = 1`` (writing out of bounds). The values are the
    same bits either way; eagerly the index keeps its own rounding of the gradients.
    """
    if not torch.compiler.is_compiling():
        return x[:, pa]
    e = x.shape[1]
    rest = x.shape[2:]
    parts = [x] + [x[:, i : i + 1].expand(x.shape[0], e - 1 - i, *rest) for i in range(e - 1)]
    return _cat(parts, 1)


def _second_of_pairs(x: torch.Tensor, pb: torch.Tensor) -> torch.Tensor:
    """``x[:, pb]`` for ``x [B, E, ...]`` and :func:`pair_indices`' ``pb [P]`` (as ``_first_of_pairs``)."""
    if not torch.compiler.is_compiling():
        return x[:, pb]
    e = x.shape[1]
    return _cat([x] + [x[:, i + 1 :] for i in range(e - 1)], 1)


# Q is formed in blocks of (problems, output pairs) of at most this many elements (at least one
# matrix), so that a block stays in the CPU's cache while it is read four times; Q is never kept
# for the backward pass, so this also bounds the memory. Change it with q_block_elements
# (``scripts/bench.py batch --q-chunk 200000 2000000`` times the rollouts with either bound).
Q_CHUNK_ELEMENTS = 200_000
# under torch.compile: the bound per problem of a pair-halving schedule (see _pair_chunks)
Q_COMPILED_CHUNK_ELEMENTS = 2_000_000


@contextmanager
def q_block_elements(elements: int) -> Iterator[None]:
    """Within the ``with`` block, form the ``[pairs, n, n]`` matrices ``Q`` in blocks of at most
    ``elements`` entries (at least one ``[n, n]`` matrix) in eager rollouts.

    The block size changes speed and memory only, never a bit of the results: every block's
    products are per-matrix BLAS calls. The default (200,000 float64 entries, 1.6 MB) suits a CPU
    cache; a GPU may want larger blocks. Not thread-safe: it sets a module-wide bound.

    Raises:
        ValueError: ``elements`` is not a positive integer.
    """
    global Q_CHUNK_ELEMENTS
    if isinstance(elements, bool) or not isinstance(elements, int) or elements < 1:
        raise ValueError(f"q_block_elements needs a positive integer, got {elements!r}")
    before, Q_CHUNK_ELEMENTS = Q_CHUNK_ELEMENTS, elements
    try:
        yield
    finally:
        Q_CHUNK_ELEMENTS = before


def _pair_chunks(b: int, p: int, n: int) -> list[tuple[int, int, int, int]]:
    """Blocks ``(b0, b1, s0, s1)`` of problems ``[b0, b1)`` and pairs ``[s0, s1)`` covering ``[b, p]``.

    Eagerly, each block's ``Q`` holds at most ``Q_CHUNK_ELEMENTS`` (at least one matrix): whole
    problems (all pairs) while one problem's fit, else one problem's pairs a few at a time. Every
    block's products are per-matrix BLAS calls, so the blocks change no bits.

    Under :func:`torch.compile` the blocks keep every problem and are all pairs if one problem's
    fit in ``Q_COMPILED_CHUNK_ELEMENTS``, else halves, quarters, ... down to one pair: the block
    depends on neither ``B`` nor ``n`` except through comparisons of ``n`` with that bound, so that
    a compiled rollout keeps one graph over every batch size and a range of ``n`` (at most one more
    each time ``n`` crosses a halving threshold).
    """
    if torch.compiler.is_compiling():
        step = p
        while step > 1 and step * n * n > Q_COMPILED_CHUNK_ELEMENTS:
            step = (step + 1) // 2
        return [(0, b, s, min(p, s + step)) for s in range(0, p, step)]
    per_problem = p * n * n
    if per_problem <= Q_CHUNK_ELEMENTS:
        rows = max(1, Q_CHUNK_ELEMENTS // per_problem)
        return [(r, min(b, r + rows), 0, p) for r in range(0, b, rows)]
    step = max(1, Q_CHUNK_ELEMENTS // (n * n))
    return [(r, r + 1, s, min(p, s + step)) for r in range(b) for s in range(0, p, step)]


class _PairContraction(torch.autograd.Function):
    r"""``beta_a^T Q beta_b`` and ``sum(K^{-1} ∘ Q)`` with ``Q = exp(u_j + v_k + 2 A_j·B_k)``.

    Shapes: ``u, v [B, P, n]``, ``A, Bm [B, P, n, D]``, ``wa, wb [B', P, n]``, ``k_inv [B', E, n, n]``
    (the first ``E`` pairs are the diagonal ones) or ``None``, with ``B'`` either ``B`` (one GP per
    input distribution) or 1 (one GP for all). Returns ``[B, P]`` and ``[B, E]``.

    ``Q`` is formed a block of problems and pairs at a time (:func:`_pair_chunks`), which keeps it
    in cache and bounds the memory.
    When a gradient is wanted, the forward pass also forms the four thin products that the whole
    backward pass needs, while each ``Q`` (and ``H = K^{-1} ∘ Q`` of a diagonal pair) is at hand:
    with ``G = Q ∘ (g wa wb^T + g_tr K^{-1})`` the gradient of the exponent,

    .. math::
        G [B, 1] = g\, w_a ∘ Q [w_b ∘ B, w_b] + g_{tr} H [B, 1], \qquad
        G^T [A, 1] = g\, w_b ∘ Q^T [w_a ∘ A, w_a] + g_{tr} H^T [A, 1],

    whose columns give ``dA / 2, du`` and ``dB / 2, dv``. So no ``[n, n]`` matrix is kept for,
    formed in, or recomputed by the backward pass: per pair, ``Q`` is written once and read in two
    BLAS products; a diagonal pair's ``Q`` is then turned into ``H`` in place and read in two more.

    "When a gradient is wanted" means: when one of ``u, v, A, Bm, wa, wb`` requires one and
    ``grad_enabled`` (the caller's :func:`torch.is_grad_enabled`; inside ``forward`` grad mode is
    always off) is true. Otherwise the forward pass forms only
    ``Q w_b`` (one ``gemv``) and the traces (one ``dot`` each; under :func:`torch.compile`, plain
    products). The two paths agree to rounding, not bit for bit. Gradients with respect to
    ``k_inv`` are not supported (the GP's terms are constants of a rollout).
    """

    @staticmethod
    def _q(u, v, a, bm):
        # one matrix product gives the whole exponent: [2A, u, 1] [B, 1, v]^T = 2 A B^T + u 1^T + 1 v^T
        # (the right factor is built already transposed: MKL is faster with a contiguous [D + 2, n]
        # factor than with the transposed view, and gives identical bits)
        one = torch.ones_like(u).unsqueeze(-1)
        left = torch.cat([2.0 * a, u.unsqueeze(-1), one], -1)
        right_t = torch.cat([bm.mT, one.mT, v.unsqueeze(-2)], -2)  # [B, P, D + 2, n]
        return torch.matmul(left, right_t).exp_()

    @staticmethod
    def forward(ctx, u, v, a, bm, wa, wb, k_inv, grad_enabled=True):
        b, p, n = u.shape
        e = 0 if k_inv is None else k_inv.shape[1]
        if len(ctx.needs_input_grad) > 6 and ctx.needs_input_grad[6]:
            raise ValueError("_PairContraction: gradients with respect to k_inv are not supported; detach it")
        grad = grad_enabled and any(ctx.needs_input_grad[:6])
        shared = wa.shape[0] == 1 and b > 1  # one GP's terms for every problem
        rows, cols, h_rows, h_cols, tr = [], [], [], [], []  # per block, in (problem, pair) order
        for b0, b1, s0, s1 in _pair_chunks(b, p, n):
            g0, g1 = (0, 1) if shared else (b0, b1)
            whole = (b0, b1, s0, s1) == (0, b, 0, p)
            u_c, v_c, a_c, b_c = (u, v, a, bm) if whole else (x[b0:b1, s0:s1] for x in (u, v, a, bm))
            wa_c, wb_c = (wa, wb) if whole else (wa[g0:g1, s0:s1], wb[g0:g1, s0:s1])
            q = _PairContraction._q(u_c, v_c, a_c, b_c)
            k = max(0, min(s1, e) - s0)  # the block's diagonal pairs come first
            kin = None if k == 0 else k_inv[g0:g1, s0 : s0 + k]
            if not grad:
                rows.append(_matvec(q, wb_c).unsqueeze(-1))
                if k > 0:  # one dot product each, no [n, n] temporary
                    tr.append(_dots(q[:, :k], kin))
                continue
            ones = torch.ones_like(u_c).unsqueeze(-1)
            b1_, a1_ = torch.cat([b_c, ones], -1), torch.cat([a_c, ones], -1)  # [B, c, n, D + 1]: [B, 1], [A, 1]
            xb, xa = wb_c.unsqueeze(-1) * b1_, wa_c.unsqueeze(-1) * a1_
            rows.append(torch.matmul(q, xb))  # Q [w_b ∘ B, w_b]
            # Q^T X as (X^T Q)^T: row-major reads of Q
            cols.append(torch.matmul(xa.mT, q).mT)  # Q^T [w_a ∘ A, w_a]
            if k > 0:
                hq = q[:, :k].mul_(kin)  # H = K^{-1} ∘ Q, in place: Q's diagonal pairs are done
                hr = torch.matmul(hq, b1_[:, :k])  # [B, k, n, D + 1]
                h_rows.append(hr)
                h_cols.append(torch.matmul(a1_[:, :k].mT, hq).mT)
                tr.append(hr[..., -1].sum(-1))  # sum(H) = 1^T (H 1)
        blocks = _pair_chunks(b, p, n)
        rows = _assemble(rows, blocks)  # [B, P, n, D + 1] (without a gradient: [B, P, n, 1]); last column Q w_b
        qwb = rows[..., -1]
        tr = _assemble(tr, blocks, e) if tr else u.new_zeros(b, 0)
        bqb = (wa * qwb).sum(-1)
        if grad:
            cols = _assemble(cols, blocks)
            h_rows = _assemble(h_rows, blocks, e) if h_rows else None
            h_cols = _assemble(h_cols, blocks, e) if h_cols else None
            ctx.save_for_backward(wa, wb, rows, cols, h_rows, h_cols)
        return bqb, tr

    @staticmethod
    def backward(ctx, g_bqb, g_tr):
        wa, wb, rows, cols, h_rows, h_cols = ctx.saved_tensors
        g1 = g_bqb.unsqueeze(-1)  # [B, P, 1]
        ga, gb = (g1 * wa).unsqueeze(-1), (g1 * wb).unsqueeze(-1)  # [B, P, n, 1]
        r_a, r_b = ga * rows, gb * cols  # [B, P, n, D + 1]: G [B, 1] and G^T [A, 1], off the trace term
        if h_rows is not None:
            e = h_rows.shape[1]
            gt = g_tr[:, :, None, None]
            r_a = torch.cat([r_a[:, :e] + gt * h_rows, r_a[:, e:]], 1)
            r_b = torch.cat([r_b[:, :e] + gt * h_cols, r_b[:, e:]], 1)
        d_wa = _sum_to(g1 * rows[..., -1], wa) if ctx.needs_input_grad[4] else None
        d_wb = _sum_to(g1 * cols[..., -1], wb) if ctx.needs_input_grad[5] else None
        return r_a[..., -1], r_b[..., -1], 2.0 * r_a[..., :-1], 2.0 * r_b[..., :-1], d_wa, d_wb, None, None


def _sum_to(g: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """The gradient ``g [B, ...]`` of a term ``like [B', ...]`` broadcast over ``B`` (``B' = 1``) or not."""
    return g if g.shape[0] == like.shape[0] else g.sum(0, keepdim=True)


def _matvec(q: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``q @ w`` for ``q [B, P, n, n]``, ``w [B', P, n]``: ``[B, P, n]``, one BLAS ``gemv`` per matrix.

    (On a CPU this is faster than a batched ``bmm`` with one column.)
    Under :func:`torch.compile` it is the plain product, which inductor schedules itself.
    """
    if torch.compiler.is_compiling():
        return torch.matmul(q, w.unsqueeze(-1)).squeeze(-1)
    b, p, n, _ = q.shape
    out = q.new_empty(b, p, n)
    one = w.shape[0] == 1
    for i in range(b):
        for j in range(p):
            torch.mv(q[i, j], w[0 if one else i, j], out=out[i, j])
    return out


def _dots(q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """``sum(q ∘ k)`` over the last two dims for ``q [B, P, n, n]``, ``k [B', P, n, n]``: ``[B, P]``.

    One BLAS ``dot`` per matrix, with no ``[n, n]`` temporary (on a CPU this is faster than a
    one-element ``bmm``). Under :func:`torch.compile` it is the plain
    product and sum, which inductor fuses into one pass without the temporary.
    """
    if torch.compiler.is_compiling():
        return (q * k).sum((-2, -1))
    b, p = q.shape[:2]
    out = q.new_empty(b, p)
    one = k.shape[0] == 1
    for i in range(b):
        for j in range(p):
            out[i, j] = torch.dot(q[i, j].reshape(-1), k[0 if one else i, j].reshape(-1))
    return out


def _cat(parts: list[torch.Tensor], dim: int) -> torch.Tensor:
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim)


def _assemble(parts: list[torch.Tensor], blocks: list[tuple[int, int, int, int]], pairs: int | None = None):
    """Join per-block results ``[b1 - b0, s1 - s0, ...]`` (:func:`_pair_chunks`) into ``[B, P, ...]``.

    ``pairs``: only the first ``pairs`` pairs have results (the diagonal ones); blocks without any
    are skipped in ``parts``.
    """
    if len(parts) == 1:
        return parts[0]
    per_row: dict[int, list[torch.Tensor]] = {}
    it = iter(parts)
    for b0, _, s0, _ in blocks:
        if pairs is None or s0 < pairs:
            per_row.setdefault(b0, []).append(next(it))
    return _cat([_cat(row, 1) for row in per_row.values()], 0)


@dataclass
class _Prepared:
    """Quantities of :class:`PredictiveTerms` that do not depend on the input distribution.

    ``terms`` holds the terms with their problem dimension ``B'`` (1 for unbatched terms).
    """

    terms: PredictiveTerms
    pa: torch.Tensor
    pb: torch.Tensor
    weights: torch.Tensor  # [B', E + P, D]: 1/l_e for the means, sqrt(1/l_a^2 + 1/l_b^2) for the pairs
    inv_ls: torch.Tensor  # [B', E, D]
    il2: torch.Tensor  # [B', E, D]
    beta_a: torch.Tensor  # [B', P, n]
    beta_b: torch.Tensor
    sf2_pair: torch.Tensor  # [B', P]
    scatter: torch.Tensor  # [P, E * E]
    prior: torch.Tensor | None  # [B', E]

    @property
    def batch(self) -> int:
        """``B'``: the number of GPs (1 for unbatched terms)."""
        return self.terms.inputs.shape[0]


_FIELDS = ("inputs", "beta", "lengthscales", "signal_var", "k_inv", "prior_scale", "noise_var")
_RANKS = {"inputs": 2, "beta": 2, "lengthscales": 2, "signal_var": 1, "k_inv": 3, "prior_scale": 1, "noise_var": 1}


def _batched(terms: PredictiveTerms) -> PredictiveTerms:
    """``terms`` with a leading problem dimension (of size 1 where it had none)."""
    if terms.inputs.dim() == 3:
        return terms
    fields = {f: getattr(terms, f) for f in _FIELDS}
    return PredictiveTerms(**{f: None if v is None else v.unsqueeze(0) for f, v in fields.items()})


def stack_terms(terms: list[PredictiveTerms]) -> PredictiveTerms:
    """The terms of ``B`` GPs of the same size, stacked along a leading problem dimension.

    Args:
        terms: ``B`` unbatched :class:`PredictiveTerms` (``inputs [n, D]`` each, the same ``n``,
            ``D`` and ``E``, and the same fields present).

    Returns:
        :class:`PredictiveTerms` with ``inputs [B, n, D]``, ``beta [B, E, n]``, ``k_inv [B, E, n, n]``, ...
    """
    if not terms:
        raise ValueError("stack_terms needs the terms of at least one GP")
    fields = {}
    for f in _FIELDS:
        values = [getattr(t, f) for t in terms]
        present = {v is not None for v in values}
        if len(present) > 1:
            raise ValueError(f"stack_terms: {f} is set for some GPs and not for others")
        if values[0] is None:
            fields[f] = None
            continue
        shapes = {tuple(v.shape) for v in values}
        if len(shapes) != 1 or values[0].dim() != _RANKS[f]:
            raise ValueError(f"stack_terms: {f} must have one unbatched shape, got {sorted(shapes)}")
        fields[f] = torch.stack(values)
    return PredictiveTerms(**fields)


def _prepared_fields(prep: _Prepared) -> list[torch.Tensor]:
    """The tensors of ``prep`` with a leading problem dimension ``B'``."""
    t_ = prep.terms
    out = [getattr(t_, f) for f in _FIELDS]
    out += [prep.weights, prep.inv_ls, prep.il2, prep.beta_a, prep.beta_b, prep.sf2_pair, prep.prior]
    return [x for x in out if x is not None]


def repeat_prepared(prep: _Prepared, times: int) -> _Prepared:
    """``prep`` (``B' = 1``) as ``times`` identical problems (``B' = times``), in new memory.

    Gradients of the copies flow back to the one set of terms.
    """
    if prep.batch != 1:
        raise ValueError(f"repeat_prepared needs the terms of one GP, got {prep.batch}")

    def rep(x):
        return None if x is None else torch.cat([x] * times)

    terms = PredictiveTerms(**{f: rep(getattr(prep.terms, f)) for f in _FIELDS})
    return _Prepared(
        terms,
        prep.pa,
        prep.pb,
        rep(prep.weights),
        rep(prep.inv_ls),
        rep(prep.il2),
        rep(prep.beta_a),
        rep(prep.beta_b),
        rep(prep.sf2_pair),
        prep.scatter,
        rep(prep.prior),
    )


def mark_batch_dynamic(prep: _Prepared) -> None:
    """Mark the problem dimension ``B'`` of ``prep``'s tensors as dynamic for :func:`torch.compile`."""
    for x in _prepared_fields(prep):
        torch._dynamo.mark_dynamic(x, 0)


def prepare(terms: PredictiveTerms) -> _Prepared:
    """Precompute what :func:`moment_match` needs from ``terms``, for many calls on the same terms.

    :func:`moment_match` accepts the result in place of ``terms`` and then skips this work; a
    rollout prepares its GP's and its policy's terms once for all its steps. Gradients flow
    through the prepared tensors back to ``terms``.

    Args:
        terms: :class:`PredictiveTerms`, unbatched or with a leading problem dimension ``B``.

    Returns:
        The prepared terms (an opaque object; already-prepared terms are returned as they are).
    """
    if isinstance(terms, _Prepared):
        return terms
    terms = _batched(terms)
    e = terms.lengthscales.shape[1]
    pa, pb = pair_indices(e, terms.lengthscales.device)
    inv_ls = 1.0 / terms.lengthscales
    il2 = inv_ls**2
    weights = torch.cat([inv_ls, torch.sqrt(il2[:, pa] + il2[:, pb])], 1)
    scatter = torch.zeros(len(pa), e * e, dtype=inv_ls.dtype, device=inv_ls.device)
    rows = torch.arange(len(pa), device=inv_ls.device)
    scatter[rows, pa * e + pb] = 1.0
    scatter[rows, pb * e + pa] = 1.0
    prior = None
    if terms.k_inv is not None:
        prior = terms.signal_var * (terms.prior_scale if terms.prior_scale is not None else 1.0)
        if not terms.k_inv.is_contiguous():  # the elementwise products with Q stream through it
            terms = PredictiveTerms(**{**terms.__dict__, "k_inv": terms.k_inv.contiguous()})
    return _Prepared(
        terms,
        pa,
        pb,
        weights,
        inv_ls,
        il2,
        terms.beta[:, pa],
        terms.beta[:, pb],
        terms.signal_var[:, pa] * terms.signal_var[:, pb],
        scatter,
        prior,
    )


def moment_match(terms, mean: torch.Tensor, cov: torch.Tensor, observation_noise: bool = False):
    """Exact predictive moments of the outputs at Gaussian inputs.

    Args:
        terms: the GP's :class:`PredictiveTerms` (or their :func:`prepare` d form): unbatched, or
            with a leading dimension ``B`` (one GP per input distribution, :func:`stack_terms`).
        mean: ``[B, D]`` input means.
        cov: ``[B, D, D]`` input covariances.
        observation_noise: add ``terms.noise_var`` to the output variances.

    Returns:
        ``(mu [B, E], sigma [B, E, E], v [B, D, E])`` where ``v = S^{-1} Cov[x, Δ]`` (PILCO's form,
        computed without inverting ``S``); ``Cov[x, Δ] = cov @ v``.

    Raises:
        ValueError: (one line) ``mean`` or ``cov`` of the wrong shape, not finite, or ``cov`` not
            symmetric positive semi-definite.
        MomentMatchingError: the moments are not a valid Gaussian.
    """
    prep = prepare(terms)
    check_gaussian_batch(mean, cov, prep.terms.inputs.shape[-1])
    mu, sigma, v, info = moment_match_ex(prep, mean, cov, observation_noise)
    check_info(info, "input covariance")
    return mu, sigma, v


def check_info(info: torch.Tensor, what: str) -> None:
    """Raise :class:`MomentMatchingError` if any entry of a ``*_ex`` function's ``info`` is non-zero."""
    if bool((info != 0).any()):
        raise MomentMatchingError(f"{what} is not positive semi-definite (or not finite)")


def moment_match_ex(terms, mean: torch.Tensor, cov: torch.Tensor, observation_noise: bool = False):
    """:func:`moment_match` without the check: also returns ``info [B]``, non-zero where it failed.

    Like :func:`torch.linalg.cholesky_ex`, it never synchronises on the data (no Python branch
    on a tensor's value), so it can run inside a :func:`torch.compile` d region; where ``info`` is
    non-zero the other outputs are meaningless.

    Returns:
        ``(mu [B, E], sigma [B, E, E], v [B, D, E], info [B])``.
    """
    prep = prepare(terms)
    t_ = prep.terms
    x, beta, sf2 = t_.inputs, t_.beta, t_.signal_var  # [B', n, D], [B', E, n], [B', E]
    e, d = t_.lengthscales.shape[1:]
    b = mean.shape[0]
    if prep.batch not in (1, b):
        raise ValueError(f"terms of {prep.batch} GPs for {b} input distributions")
    nu = x - mean.unsqueeze(1)  # [B, n, D]
    eye = torch.eye(d, dtype=mean.dtype, device=mean.device)

    # one batched Cholesky for all E + P matrices diag(w) S diag(w) + I
    w = prep.weights  # [B', E + P, D]
    mats = w[:, :, :, None] * cov.unsqueeze(1) * w[:, :, None, :] + eye  # [B, E + P, D, D]
    chol, info = torch.linalg.cholesky_ex(mats)
    info = info.amax(-1)  # [B]
    logdet = 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)  # [B, E + P]

    # ---- mean and input-output covariance, per output
    inv_ls = prep.inv_ls
    scaled = nu.unsqueeze(1) * inv_ls[:, :, None, :]  # [B, E, n, D]  nu / l
    t = torch.cholesky_solve(scaled.mT, chol[:, :e]).mT  # [B, E, n, D] = scaled B^{-1}
    expo = torch.exp(-0.5 * (scaled * t).sum(-1))  # [B, E, n]
    c = sf2 * torch.exp(-0.5 * logdet[:, :e])  # [B, E]
    lb = expo * beta  # [B, E, n]
    mu = c * lb.sum(-1)  # [B, E]
    tl = t * inv_ls[:, :, None, :]  # (S + Lambda)^{-1} nu   [B, E, n, D]
    v = (c.unsqueeze(-1) * (tl * lb.unsqueeze(-1)).sum(-2)).mT  # [B, D, E]

    # ---- output covariance over the distinct pairs
    # with W = diag(w_p), M = W S W + I:  R^{-1} S / 2 = W^{-1} (I - M^{-1}) W^{-1} / 2,  |R| = |M|
    winv = 1.0 / w[:, e:]  # [B', P, D]
    m_inv = torch.cholesky_inverse(chol[:, e:])  # [B, P, D, D]
    tmat = 0.5 * winv[:, :, :, None] * (eye - m_inv) * winv[:, :, None, :]
    ii_e = nu.unsqueeze(1) * prep.il2[:, :, None, :]  # [B, E, n, D]  nu / l_e^2
    k_e = -0.5 * (nu.unsqueeze(1) * ii_e).sum(-1)  # [B, E, n]
    pa, pb = prep.pa, prep.pb
    ii, ij = _first_of_pairs(ii_e, pa), _second_of_pairs(ii_e, pb)  # [B, P, n, D]
    ii_t = torch.matmul(ii, tmat)
    u = _first_of_pairs(k_e, pa) + (ii_t * ii).sum(-1)
    vv = _second_of_pairs(k_e, pb) + (torch.matmul(ij, tmat) * ij).sum(-1)
    bqb, tr = _PairContraction.apply(u, vv, ii_t, ij, prep.beta_a, prep.beta_b, t_.k_inv, torch.is_grad_enabled())
    scale = prep.sf2_pair * torch.exp(-0.5 * logdet[:, e:])  # [B, P]
    pair_cov = scale * bqb - _first_of_pairs(mu, pa) * _second_of_pairs(mu, pb)
    if prep.prior is not None:
        pair_cov = torch.cat([pair_cov[:, :e] + prep.prior - scale[:, :e] * tr, pair_cov[:, e:]], -1)
    if observation_noise and t_.noise_var is not None:
        pair_cov = torch.cat([pair_cov[:, :e] + t_.noise_var, pair_cov[:, e:]], -1)
    sigma = (pair_cov @ prep.scatter).view(b, e, e)
    return mu, sigma, v, info
