# CUT3R + MeMix: G = M_t, M_t = Bottom-k mask (the k = 708 of 768 least aligned
# tokens are written), score = <candidate state, mean projected image token>. As in the
# authors' code the mask also applies on the first frame.
version: 1
name: cut3r_memix
description: "CUT3R + MeMix: no gate x Bottom-k mask (k = 708 of 768), dot(candidate, image)"
score: {name: dot, params: {state: candidate, tokens: image}}
partition: {name: contiguous}
selector: {name: bottom_k, params: {k: "708/768"}}
gate: {name: none}
writer: {name: single}
first_frame: masked
seed: 0
