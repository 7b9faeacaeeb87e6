# Paper ablation (routing policy and score design), base = ttt3r_memix: write k tokens drawn uniformly at random (seeded by seed).
version: 1
name: ttt3r_memix_randomk
description: "TTT3R + MeMix ablation: Random-k (k = 708 of 768, seed 0)"
score: {name: dot, params: {state: candidate, tokens: image}}
partition: {name: contiguous}
selector: {name: random_k, params: {k: "708/768"}}
gate: {name: ttt3r}
writer: {name: single}
first_frame: masked
seed: 0
