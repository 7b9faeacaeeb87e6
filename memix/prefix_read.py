"""``prefix_read: selected``: MeMix's pose sparse read, as a policy option.

In the MeMix code the pose token (the image stream's prefix query) may attend, in the image
stream's cross-attention on the state, only to the state tokens that its Bottom-k rule selects
for the frame; every other image-stream query still reads the whole state. The selection is
made **before** the decoder runs, so it scores the state the decoder reads, S_{t−1} (not the
candidate Ŝ_t the write mask scores): ⟨S_{t−1}[j], x̄_t⟩ with the frame's mean image token.

memix generalises it to any policy whose score can run before the decoder: the policy's score
is evaluated with S_{t−1} standing in for the candidate, then its partition and selector (the
frame's ``override_next_frame`` k or mask included) give the readable tokens. As in the MeMix
code, the read is left unrestricted on a frame where some batch item selects nothing (k ≤ 0)
or every item selects everything, and the restriction applies on every frame, first frames
included. A ``random_k`` selector draws the read selection from a copy of the generator, so
the write mask's draws are the ones it would make without the read.

The adapter asks for the mask with ``engine.prefix_read_mask()`` once the frame has begun, and
applies it (CUT3R: an additive mask of ``finfo.min`` on the unselected state keys of the pose
query row in ``dec_blocks[i].cross_attn``, as MeMix does).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch

from memix import rule
from memix.errors import PolicyError

if TYPE_CHECKING:
    from torch import Tensor


def mode_of(policy: Any, score: Any, selector: Any) -> str:
    """The policy's ``prefix_read`` (``"all"`` when it has none), checked to be feasible."""
    mode = "all" if policy is None else str(policy.prefix_read or "all")
    if mode == "selected":
        check_readable_policy(score, selector)
    return mode


def check_readable_policy(score: Any, selector: Any) -> None:
    """Refuse a policy whose selection cannot be made before the decoder runs."""
    if not selector.needs_scores:
        return
    if score.needs_decoded_tokens:
        raise PolicyError(
            f"prefix_read: selected: score {type(score).__name__} reads the decoded image "
            "tokens Y_t, which exist only after the decoder ran; the read selection is made "
            "before it (use tokens: image)",
            source="<policy>",
        )
    if score.needs_attention:
        raise PolicyError(
            f"prefix_read: selected: score {type(score).__name__} needs this frame's "
            "cross-attention, which exists only inside the decoder; the read selection is "
            "made before it (use dot or cos)",
            source="<policy>",
        )


def read_mask(session: Any, frame: Any) -> Tensor | None:
    """BoolTensor [B, S] of the state tokens the prefix queries may read this frame, or None
    (no restriction). ``session`` is the :class:`~memix.session.UpdateSession`, ``frame`` its
    current frame state."""
    prev = frame.tokens.prev_state
    b, s = prev.shape[:2]
    device = prev.device
    if frame.override_mask is not None:
        mask = frame.override_mask.to(device).expand(b, s)
    else:
        selector = session.selector
        p = session._num_patches
        if selector.needs_scores:
            ctx = session._context(frame, prev, prev, None, None)
            scores = session.score(ctx)
            patch = rule.patch_scores(
                scores.float(),
                session._pot_on(device),
                p,
                identity=session._identity_partition,
            )
        else:
            patch = torch.zeros(b, p, dtype=torch.float32, device=device)
        generator = torch.Generator(device="cpu")
        generator.set_state(session._generator.get_state())
        if frame.override_k is not None:
            patch_mask = selector(patch, generator, k=frame.override_k)
        else:
            patch_mask = selector(patch, generator)
        mask = rule.token_mask(patch_mask, session._pot_on(device))
    counts = mask.sum(dim=1)
    if bool((counts == 0).any()) or bool(mask.all()):
        return None
    return mask
