# Paper ablation (routing policy and score design), base = ttt3r_memix: the blend is applied inside every state-decoder layer (the paper's full-update).
version: 1
name: ttt3r_memix_per_layer
description: "TTT3R + MeMix ablation: per-layer write-back (full-update)"
score: {name: dot, params: {state: candidate, tokens: image}}
partition: {name: contiguous}
selector: {name: bottom_k, params: {k: "708/768"}}
gate: {name: ttt3r}
writer: {name: per_layer}
first_frame: masked
seed: 0
