"""Decodes of the autoencoder beside the argmax: the rules decode, and candidate decodes.

:func:`decode_rules`: the most probable vector whose commands pass the release's command rules
(no kernel: an exact Viterbi pass of :mod:`deepcad_lit.models.validity`'s automaton).
:func:`decode_candidates`: the argmax, then the next most probable vectors.

The decoder is feed-forward: given z, every row's command and every parameter is an
independent categorical distribution, so a vector's log-probability is the sum of its
choices' log-probabilities, and the most probable vectors after the argmax differ from it
where the network was least sure. :func:`decode_candidates` enumerates them in that order
(no kernel here; ``deepcad_lit.tasks.reconstruct`` builds them and keeps the first valid):

1. candidate 0 is the argmax itself, exactly as :meth:`CADAutoencoder.decode_vectors` makes
   it (so where it builds, nothing changes);
2. then the argmax over the classes the format allows -- a used parameter never takes the
   "unused" class, a discrete one (f, b, u) stays within its range -- if that differs;
3. then, from that vector, the sets of single changes in increasing order of their summed
   log-probability cost: a row's command to its second most probable one (its parameters
   then the constrained argmax of what the new command uses), or a used parameter to its
   second most probable allowed level. Only the ``max_changes`` cheapest changes within the
   rows that matter (``rows``: e.g. the rows a protocol scores) are combined, and candidates
   equal to an earlier one there are skipped.

Every candidate after the first is valid in the format: commands in 0..5, every used
parameter within its levels, unused parameters -1 (after the representation's decode to the
release vector). Quantised representations only (``regr`` regresses its parameters: no
distribution over levels to enumerate).
"""

from __future__ import annotations

import heapq
import itertools

import numpy as np
import torch

from ..cad import macro

#: Changes (command or parameter) combined into candidates: the cheapest this many.
MAX_CHANGES = 24


def _allowed_classes(levels: tuple[int, ...], n_classes: int, device) -> torch.Tensor:
    """(n_args, n_classes) bool: the classes (value + 1) a used parameter may take."""
    allowed = torch.zeros(len(levels), n_classes, dtype=torch.bool, device=device)
    for j, n in enumerate(levels):
        allowed[j, 1:1 + n] = True
    return allowed


def _k_best_subsets(costs: list[float], k: int):
    """Non-empty subsets of ``range(len(costs))`` (costs >= 0, ascending) in nondecreasing
    order of their summed cost, at most ``k`` of them: (cost, subset) pairs."""
    if not costs or k <= 0:
        return
    heap = [(costs[0], (0,))]
    emitted = 0
    while heap and emitted < k:
        cost, subset = heapq.heappop(heap)
        yield cost, subset
        emitted += 1
        last = subset[-1]
        if last + 1 < len(costs):
            heapq.heappush(heap, (cost + costs[last + 1], subset + (last + 1,)))
            heapq.heappush(heap, (cost - costs[last] + costs[last + 1], subset[:-1] + (last + 1,)))


@torch.no_grad()
def decode_candidates(module, z: torch.Tensor, k: int, rows: torch.Tensor | None = None,
                      max_changes: int = MAX_CHANGES) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` candidate release vectors of each latent, the argmax first.

    ``module``: a :class:`~deepcad_lit.lit.CADAutoencoder` (quantised representation);
    ``z`` (B, d_z); ``rows`` (B, L) bool: the rows whose changes count (None: all). Returns
    ``(vectors (B, k, L, 17) int64, count (B,) int64)``: the first ``count[b]`` candidates of
    model ``b`` are distinct where ``rows`` says; the rest repeat the argmax.
    """
    if k < 1:
        raise ValueError(f"k={k}: at least one candidate (the argmax)")
    net, rep = module.net, module.representation
    if not net.quantized:
        raise ValueError(f"decode candidates need a quantised representation, not "
                         f"{rep.name!r} (it regresses its parameters)")
    mask = module.loss.cmd_args_mask
    hidden = net.decode_hidden(z)
    argmax = module._to_release(*net.predict_from_hidden(hidden, mask))      # candidate 0
    cmd_logp = torch.log_softmax(net.command_logits(hidden).float(), -1)      # (B, L, 6)
    allowed = _allowed_classes(rep.arg_levels, net.n_arg_classes, z.device)
    arg_logp = torch.log_softmax(net.args_logits(hidden).float(), -1)         # (B, L, n, C)
    arg_logp = arg_logp.masked_fill(~allowed, float("-inf"))
    top2_lp, top2 = arg_logp.topk(2, dim=-1)          # best and second allowed class
    cmd_top2_lp, cmd_top2 = cmd_logp.topk(2, dim=-1)
    B, L = cmd_logp.shape[:2]
    mask_np = mask.cpu().numpy().astype(bool)
    rows_np = np.ones((B, L), bool) if rows is None else rows.cpu().numpy().astype(bool)
    best_arg = (top2[..., 0] - 1).cpu().numpy()        # (B, L, n) values of the best class
    second_arg = (top2[..., 1] - 1).cpu().numpy()
    arg_cost = (top2_lp[..., 0] - top2_lp[..., 1]).cpu().numpy()
    cmd_best, cmd_second = cmd_top2[..., 0].cpu().numpy(), cmd_top2[..., 1].cpu().numpy()
    cmd_cost = (cmd_top2_lp[..., 0] - cmd_top2_lp[..., 1]).cpu().numpy()
    argmax_np = argmax.cpu().numpy()

    def assemble(b: int, changes) -> np.ndarray:
        """The representation array of model b's constrained argmax with ``changes``."""
        cmd = cmd_best[b].copy()
        value = best_arg[b].copy()
        for kind, i, j in changes:
            if kind == "cmd":
                cmd[i] = cmd_second[b, i]
        for kind, i, j in changes:
            if kind == "arg" and mask_np[cmd[i], j]:
                value[i, j] = second_arg[b, i, j]
        value[~mask_np[cmd]] = macro.PAD_VAL
        return np.concatenate([cmd[:, None], value], axis=1)

    out = np.repeat(argmax_np[:, None], k, axis=1)
    count = np.ones(B, dtype=np.int64)
    for b in range(B):
        keep = rows_np[b]
        seen = {argmax_np[b][keep].tobytes()}
        arrays = [assemble(b, ())]                    # the constrained argmax
        changes = [(float(cmd_cost[b, i]), ("cmd", i, -1)) for i in np.flatnonzero(keep)]
        changes += [(float(arg_cost[b, i, j]), ("arg", i, j)) for i in np.flatnonzero(keep)
                    for j in np.flatnonzero(mask_np[cmd_best[b, i]])]
        changes = [c for c in changes if np.isfinite(c[0])]
        changes.sort(key=lambda c: c[0])
        changes = changes[:max_changes]
        costs = [max(c, 0.0) for c, _ in changes]
        # more subsets than candidates: some repeat an earlier candidate where it counts
        subsets = _k_best_subsets(costs, 8 * k + 16)
        pending = itertools.chain(arrays, (assemble(b, [changes[i][1] for i in s])
                                           for _, s in subsets))
        for array in pending:
            if count[b] >= k:
                break
            vec = module._to_release(*_as_tensors(array[None], z.device, net))[0].cpu().numpy()
            key = vec[keep].tobytes()
            if key in seen:
                continue
            seen.add(key)
            out[b, count[b]] = vec
            count[b] += 1
    return torch.from_numpy(out), torch.from_numpy(count)


@torch.no_grad()
def decode_rules(module, z: torch.Tensor) -> torch.Tensor:
    """z (B, d_z) -> release vectors (B, L, 17) int64: the rules decode (ours, no kernel).

    The commands: the most probable rows that pass the release's command rules and end
    right after an Ext, EOS after (:func:`~deepcad_lit.models.validity.rules_commands`, an
    exact Viterbi pass); the parameters: each used one's most probable level among those the
    format allows (never the "unused" class; a discrete one within its range), as candidate 1 of
    :func:`decode_candidates`; regression representations keep the network's values. Where
    the argmax passes the rules, ends in Ext then EOS padding, and uses no "unused" class, it
    is the argmax.
    """
    from ..models.validity import rules_commands

    net, rep = module.net, module.representation
    mask = module.loss.cmd_args_mask
    hidden = net.decode_hidden(z)
    command = rules_commands(net.command_logits(hidden))
    if not net.quantized:
        return module._to_release(*net.predict_from_hidden(hidden, mask, command))
    allowed = _allowed_classes(rep.arg_levels, net.n_arg_classes, z.device)
    used = mask.to(z.device)[command]                                       # (B, L, n)
    logits = net.args_logits(hidden, used).float()                          # (k, C)
    best = logits.masked_fill(~allowed.expand(*used.shape, -1)[used], float("-inf"))
    args = torch.full(used.shape, macro.PAD_VAL, dtype=torch.long, device=z.device)
    args[used] = best.max(-1).indices - 1
    return module._to_release(command, args)


def _as_tensors(array: np.ndarray, device, net) -> tuple[torch.Tensor, torch.Tensor]:
    """(1, L, 1 + n) representation array -> (command (1, L), args (1, L, n)) tensors."""
    t = torch.as_tensor(array, dtype=torch.long, device=device)
    return t[..., 0], t[..., 1:]


def format_errors(vec: np.ndarray) -> list[str]:
    """What makes a release vector (L, 17) invalid in the format (empty: valid): commands
    outside 0..5, a used parameter outside its levels, an unused one that is not -1."""
    vec = np.asarray(vec)
    errors = []
    cmd = vec[:, 0]
    bad = np.flatnonzero((cmd < 0) | (cmd >= macro.N_COMMANDS))
    if bad.size:
        return [f"row {bad[0]}: command {cmd[bad[0]]}"]
    used = macro.CMD_ARGS_MASK[cmd]
    args = vec[:, 1:]
    levels = np.full(macro.N_ARGS, macro.ARGS_DIM)
    levels[macro.ARG["f"]] = 2
    levels[macro.ARG["b"]] = len(macro.EXTRUDE_OPERATIONS)
    levels[macro.ARG["u"]] = len(macro.EXTENT_TYPES)
    for i, j in zip(*np.nonzero(used & ((args < 0) | (args >= levels[None, :])))):
        errors.append(f"row {i}: {macro.PARAM_NAMES[j]} = {args[i, j]} outside 0..{levels[j] - 1}")
    for i, j in zip(*np.nonzero(~used & (args != macro.PAD_VAL))):
        errors.append(f"row {i}: unused {macro.PARAM_NAMES[j]} = {args[i, j]}, not -1")
    return errors


__all__ = ["decode_candidates", "decode_rules", "format_errors", "MAX_CHANGES"]
