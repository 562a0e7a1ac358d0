"""The probability that a decoded command sequence passes the release's rules, differentiably.

The decoder predicts every row's command from z and the row's position, each row apart from
the others' choices (no row is fed back), so its softmax gives, per row t, a distribution
``P_t`` over the six commands. Under that independence, the probability that a sequence drawn
row by row passes the rules a generated vector is read by
(:func:`deepcad_lit.cad.sequence.generated_rows`, protocol ``release``, then
:meth:`~deepcad_lit.cad.sequence.CADSequence.from_vector`) is exact and cheap: a forward pass
of a 17-state automaton over the 60 rows (:func:`syntax_valid_probability`). For one-hot
``P_t`` (a decoded, argmax sequence) it is 1 where those rules accept the commands, else 0.

The rules, on the commands alone (what no kernel is needed for):

- the rows are read up to the first EOS (all of them where there is none);
- they split after every Ext; each segment closed by an Ext must start with SOL
  ("a segment that does not start with SOL"), must hold at least one curve ("extrusion of an
  empty profile or loop"), and a loop (from a SOL to the next SOL or Ext) that holds a circle
  holds nothing else ("a circle inside a loop of other curves"); a loop with no curve is
  dropped;
- the rows after the last Ext are ignored, whatever they are;
- at least one Ext (none leaves an empty result).

Not covered: what the kernel finds (a degenerate profile, an empty boolean result, an invalid
B-rep) and parameters out of range; those need the parameters and a solid.

The same automaton decodes (:func:`rules_commands`): the most probable command rows that the
rules accept, an exact Viterbi pass over its states (the decoder's rows are independent given
z, so a sequence's log-probability is the sum of its rows'). The vector it stands for ends at
its first EOS, right after an Ext, and is EOS after it (the release's layout), so it is read
alike whether a reader stops at that EOS or goes on to the ground truth's length (the
release's scoring, format.md section 5), and whether it drops a dangling sketch after the
last Ext (the release) or refuses it (the strict reading): it has none. Where the argmax
sequence passes the rules, ends at an Ext and is EOS after, it is the argmax.

What it is for: the latent GAN's generator can add ``-log P(valid)`` of its decoded samples
to its loss (:class:`~deepcad_lit.lit.latent_gan.LatentGANModule`, ``validity_weight``), a
critic-side signal of decoded validity beside the paper's WGAN-gp. On the 10-minute GANs
of ``benchmarks/results/gan/latent_validity_10min.json``, 78% of the failures
of their samples (a segment without SOL, a circle among other curves, an empty profile) are
of these rules.
"""

from __future__ import annotations

import torch

from ..cad import macro as M

# --- the automaton -------------------------------------------------------------------
# A state is (extruded, where): extruded -- an Ext has closed a valid segment before; where
# -- START (a segment starts: SOL expected), SEG (inside a segment: whether it has a curve
# yet, what its current loop holds: nothing, one circle, lines / arcs), BAD (a rule broken in
# this segment: invalid if an Ext closes it, ignored if the rows end first). DEAD: invalid.
_EMPTY, _CIRCLE, _LINES = range(3)
_WHERE = (["start"] + [f"seg{has_curve}{loop}" for has_curve in (0, 1)
                       for loop in (_EMPTY, _CIRCLE, _LINES)] + ["bad"])
STATES: tuple[str, ...] = tuple(f"{w}{'+' if ext else ''}" for ext in (0, 1)
                                for w in _WHERE) + ("dead",)
N_STATES = len(STATES)
DEAD = N_STATES - 1


def _state(ext: int, where: str) -> int:
    return STATES.index(f"{where}{'+' if ext else ''}")


def _step(state: int, cmd: int) -> int:
    """The state after a row of command ``cmd`` (not EOS) in ``state``."""
    if state == DEAD:
        return DEAD
    name = STATES[state]
    ext = int(name.endswith("+"))
    where = name.rstrip("+")
    if where == "start":
        if cmd == M.SOL_IDX:
            return _state(ext, f"seg0{_EMPTY}")
        return DEAD if cmd == M.EXT_IDX else _state(ext, "bad")
    if where == "bad":
        return DEAD if cmd == M.EXT_IDX else state
    has_curve, loop = int(where[3]), int(where[4])
    if cmd == M.SOL_IDX:
        return _state(ext, f"seg{has_curve}{_EMPTY}")
    if cmd == M.EXT_IDX:
        return _state(1, "start") if has_curve else DEAD
    if cmd == M.CIRCLE_IDX:
        return _state(ext, f"seg1{_CIRCLE}") if loop == _EMPTY else _state(ext, "bad")
    if cmd in (M.LINE_IDX, M.ARC_IDX):
        return _state(ext, "bad") if loop == _CIRCLE else _state(ext, f"seg1{_LINES}")
    raise ValueError(f"command {cmd} is not a row command")


def _transitions() -> torch.Tensor:
    """(N_COMMANDS, N_STATES, N_STATES) 0/1: [c, s, s'] where a row c takes s to s'; the EOS
    slice is zero (the rows end there)."""
    table = torch.zeros(M.N_COMMANDS, N_STATES, N_STATES)
    for cmd in range(M.N_COMMANDS):
        if cmd == M.EOS_IDX:
            continue
        for s in range(N_STATES):
            table[cmd, s, _step(s, cmd)] = 1.0
    return table


TRANSITIONS = _transitions()
#: the states in which the rows may end (at an EOS or after the last row): an Ext has closed
#: a valid segment, and no rule is broken in a segment that an Ext closes
ACCEPT = torch.tensor([STATES[s].endswith("+") for s in range(N_STATES)])
START = _state(0, "start")
#: where the rules decode may end: right after an Ext (no rows after the last Ext but EOS,
#: so that every reader -- the release's, which drops them, and the strict one, which
#: refuses a dangling sketch -- reads the same model)
CLOSED = torch.tensor([s == _state(1, "start") for s in range(N_STATES)])


def syntax_valid_probability(cmd_probs: torch.Tensor) -> torch.Tensor:
    """(B, L, 6) per-row command distributions (softmax of the decoder's command logits, the
    rows independent) -> (B,) the probability that a sequence drawn row by row passes the
    release's command rules (module doc). Differentiable; exact for one-hot rows."""
    if cmd_probs.ndim != 3 or cmd_probs.shape[-1] != M.N_COMMANDS:
        raise ValueError(f"command distributions of shape {tuple(cmd_probs.shape)}, expected "
                         f"(B, L, {M.N_COMMANDS})")
    table = TRANSITIONS.to(cmd_probs)
    accept = ACCEPT.to(cmd_probs.device).to(cmd_probs.dtype)
    alpha = torch.zeros(cmd_probs.shape[0], N_STATES, dtype=cmd_probs.dtype,
                        device=cmd_probs.device)
    alpha[:, START] = 1.0
    valid = torch.zeros_like(alpha[:, 0])
    for t in range(cmd_probs.shape[1]):
        p = cmd_probs[:, t]                                   # (B, 6)
        valid = valid + p[:, M.EOS_IDX] * (alpha @ accept)    # the rows end here
        # next state distribution: sum over the row's command of P(c) * alpha T[c]
        alpha = torch.einsum("bc,bs,cst->bt", p, alpha, table)
    return valid + alpha @ accept                             # no EOS: all rows read


def syntax_nll(cmd_logits: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """(B, L, 6) command logits -> (B,) ``-log P(valid)`` of :func:`syntax_valid_probability`
    (clamped at ``eps``, so a sample no rule admits gives a finite loss)."""
    prob = syntax_valid_probability(torch.softmax(cmd_logits.float(), dim=-1))
    return -torch.log(prob.clamp_min(eps))


def _incoming() -> tuple[torch.Tensor, torch.Tensor]:
    """(N_STATES, N_STATES * N_COMMANDS) bool: [s', s * N_COMMANDS + c] where row c takes s
    to s' (EOS never: it ends the rows), and the same pairs' previous states (N_STATES *
    N_COMMANDS,) int64."""
    into = TRANSITIONS.permute(2, 1, 0).reshape(N_STATES, N_STATES * M.N_COMMANDS) > 0
    into[DEAD] = False                     # no path through DEAD is ever accepted
    prev = torch.arange(N_STATES).repeat_interleave(M.N_COMMANDS)
    return into, prev


INCOMING, _PREV = _incoming()


@torch.no_grad()
def rules_commands(cmd_logits: torch.Tensor) -> torch.Tensor:
    """(B, L, 6) command logits -> (B, L) int64: the most probable command rows that pass
    the release's command rules (module doc), whose last row before the first EOS is an Ext
    (no dangling sketch: every reader reads the same model), EOS after their first EOS.

    A sequence's score is the sum over its rows of ``log_softmax(cmd_logits)`` at the row's
    command, the EOS padding after the first EOS included. Candidates: an EOS at row t right
    after an Ext that closes a valid segment (:data:`CLOSED`), or no EOS at all (the L-th row
    such an Ext). Scored in float64. Some sequence is accepted whenever
    L >= 3 (SOL, Circle, Ext); where L is too short for one, the argmax is returned.
    """
    if cmd_logits.ndim != 3 or cmd_logits.shape[-1] != M.N_COMMANDS:
        raise ValueError(f"command logits of shape {tuple(cmd_logits.shape)}, expected "
                         f"(B, L, {M.N_COMMANDS})")
    logp = torch.log_softmax(cmd_logits.double(), dim=-1)          # (B, L, 6)
    b, length, _ = logp.shape
    device = logp.device
    into, prev = INCOMING.to(device), _PREV.to(device)
    accept = CLOSED.to(device)
    neg = torch.tensor(float("-inf"), dtype=logp.dtype, device=device)
    eos = logp[..., M.EOS_IDX]                                     # (B, L)
    # pad[t] = the EOS padding's score of rows t.. (pad[L] = 0)
    pad = torch.cat([eos.flip(1).cumsum(1).flip(1), eos.new_zeros(b, 1)], dim=1)
    delta = torch.full((b, N_STATES), float("-inf"), dtype=logp.dtype, device=device)
    delta[:, START] = 0.0
    back = torch.empty((length, b, N_STATES), dtype=torch.long, device=device)
    best = torch.full((b,), float("-inf"), dtype=logp.dtype, device=device)
    best_end = torch.full((b,), -1, dtype=torch.long, device=device)   # the EOS row; L: none
    best_state = torch.zeros((b,), dtype=torch.long, device=device)
    rows = torch.arange(b, device=device)

    def consider(t: int, scores: torch.Tensor) -> None:
        """Ending the rows at t (an EOS at row t, or t = L: no EOS) from ``delta``."""
        nonlocal best
        value, state = torch.where(accept, delta, neg).max(dim=1)
        total = value + scores
        better = total > best
        best = torch.where(better, total, best)
        best_end[better] = t
        best_state[better] = state[better]

    for t in range(length):
        consider(t, eos[:, t] + pad[:, t + 1])
        pairs = delta.repeat_interleave(M.N_COMMANDS, dim=1) + logp[:, t].repeat(1, N_STATES)
        value, arg = torch.where(into, pairs.unsqueeze(1), neg).max(dim=2)   # (B, S')
        back[t] = arg
        delta = value
    consider(length, torch.zeros_like(best))
    out = torch.full((b, length), M.EOS_IDX, dtype=torch.long, device=device)
    found = torch.isfinite(best)
    if not bool(found.all()):              # no accepted reading fits L rows: the argmax
        out[~found] = logp[~found].argmax(-1)
    state = best_state.clone()
    for t in range(length - 1, -1, -1):
        active = found & (t < best_end)
        if not bool(active.any()):
            continue
        pair = back[t, rows, state]
        out[active, t] = (pair % M.N_COMMANDS)[active]
        state = torch.where(active, prev[pair], state)
    return out


__all__ = ["STATES", "rules_commands", "syntax_nll", "syntax_valid_probability"]
